//! `repro docs --check`: the tables and hashes of REPRODUCE.md and
//! docs/results.md are those the goldens give, and a changed golden number
//! makes the check fail, naming the line.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn docs_check(root: &Path) -> std::process::Output {
    Command::new(common::repro()).args(["docs", "--check", "--root"]).arg(root).output().expect("repro runs")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

#[test]
fn the_committed_docs_are_as_the_goldens_give_them() {
    let o = docs_check(&root());
    assert!(o.status.success(), "repro docs --check failed: {}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_changed_golden_number_fails_the_check_naming_the_line() {
    let tmp = std::env::temp_dir().join(format!("agmr-docs-check-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    for d in ["golden", "specs", "assets", "docs"] {
        copy_dir(&root().join(d), &tmp.join(d));
    }
    std::fs::copy(root().join("REPRODUCE.md"), tmp.join("REPRODUCE.md")).unwrap();
    assert!(docs_check(&tmp).status.success(), "the copy checks as the original");

    // The clean flat victim's R in Table 2 at the paper-committed scale: 0.981 -> 0.971.
    let golden = tmp.join("golden/table2.paper-committed.results.snap");
    let text = std::fs::read_to_string(&golden).unwrap();
    let from = "r: (0.9806927476302721, 0.0014140233868474461),";
    assert_eq!(text.matches(from).count(), 1, "the golden holds the number once");
    std::fs::write(&golden, text.replace(from, "r: (0.9706927476302721, 0.0014140233868474461),")).unwrap();

    let o = docs_check(&tmp);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("REPRODUCE.md differs from the goldens at line"), "{err}");
    assert!(err.contains("0.971 ± 0.001") && err.contains("0.981 ± 0.001"), "{err}");
    std::fs::remove_dir_all(&tmp).unwrap();
}
