//! The code's shape to keep: the top-level modules of `src/` import each
//! other without a cycle, so data flows one way (spec -> stage -> report,
//! both reading the file schemas of `artifacts`) and each layer can be read
//! without the ones above it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Every `crate::<module>` a file names (doc text included: a doc link is a dependency too).
fn named_modules(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for (i, _) in text.match_indices("crate::") {
        let rest = &text[i + "crate::".len()..];
        let name: String = rest.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
        let before = text[..i].chars().last();
        // `agmr_repro::crate::` never occurs; skip identifiers that merely end in "crate".
        if !name.is_empty() && !before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
            out.insert(name);
        }
    }
    out
}

fn graph() -> BTreeMap<String, BTreeSet<String>> {
    fn walk(dir: &Path, top: Option<&str>, g: &mut BTreeMap<String, BTreeSet<String>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_stem().unwrap().to_string_lossy().into_owned();
            if p.is_dir() {
                walk(&p, Some(top.unwrap_or(&name)), g);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let module = top.map(str::to_owned).unwrap_or(name);
                // The crate root and the binary's CLI sit above every module.
                if ["lib", "main", "cli"].contains(&module.as_str()) {
                    continue;
                }
                let deps = named_modules(&std::fs::read_to_string(&p).unwrap());
                g.entry(module.clone()).or_default().extend(deps.into_iter().filter(|d| *d != module));
            }
        }
    }
    let mut g = BTreeMap::new();
    walk(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"), None, &mut g);
    g
}

/// A cycle through `start`, if any (depth-first).
fn cycle(g: &BTreeMap<String, BTreeSet<String>>, path: &mut Vec<String>, done: &mut BTreeSet<String>) -> Option<Vec<String>> {
    let here = path.last().unwrap().clone();
    for next in g.get(&here).into_iter().flatten() {
        if let Some(i) = path.iter().position(|m| m == next) {
            let mut c = path[i..].to_vec();
            c.push(next.clone());
            return Some(c);
        }
        if done.contains(next) {
            continue;
        }
        path.push(next.clone());
        if let Some(c) = cycle(g, path, done) {
            return Some(c);
        }
        path.pop();
    }
    done.insert(here);
    None
}

#[test]
fn modules_import_each_other_without_a_cycle() {
    let g = graph();
    assert!(g.contains_key("stage") && g["stage"].contains("report"), "the scan found no stage -> report edge: {g:?}");
    let mut done = BTreeSet::new();
    for m in g.keys() {
        if let Some(c) = cycle(&g, &mut vec![m.clone()], &mut done) {
            panic!("import cycle: {}", c.join(" -> "));
        }
    }
}

#[test]
fn the_scan_sees_a_cycle_when_there_is_one() {
    let mut g = BTreeMap::new();
    g.insert("report".to_string(), BTreeSet::from(["stage".to_string()]));
    g.insert("stage".to_string(), BTreeSet::from(["report".to_string()]));
    assert_eq!(cycle(&g, &mut vec!["report".into()], &mut BTreeSet::new()).unwrap(), ["report", "stage", "report"]);
    assert_eq!(named_modules("use crate::stage::exec; // not_crate::x"), BTreeSet::from(["stage".to_string()]));
}

/// The `.rs` files of a folder of `src/`, by stem.
fn files(dir: &str) -> BTreeSet<String> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("src").join(dir);
    std::fs::read_dir(d)
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == "rs").then(|| p.file_stem().unwrap().to_string_lossy().into_owned())
        })
        .collect()
}

#[test]
fn src_root_holds_only_the_leaves() {
    // Trainers live in train/, the evaluation in eval/, run comparison beside
    // the audit in stage/; the root keeps what every layer uses (fsio: the
    // one door through which files are read and written; interrupt: the
    // temporary files a signal removes).
    let want: BTreeSet<String> =
        ["artifacts", "error", "fsio", "hash", "interrupt", "lib", "main", "ronfile", "seed"].map(String::from).into();
    assert_eq!(files(""), want);
    assert!(files("train").is_superset(&["adversary", "defense", "sarl", "sarsa"].map(String::from).into()));
    assert!(files("eval").contains("stats") && files("stage").contains("diff"));
}

#[test]
fn no_type_name_is_defined_twice() {
    // A name that means two things (a learner and an attack, two verdicts)
    // makes every `use` a question. Each attack's own `Params` is the one
    // deliberate exception: it is always read as `fgsm::Params` and so on.
    fn walk(dir: &Path, seen: &mut BTreeMap<String, Vec<String>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, seen);
            } else if p.extension().is_some_and(|x| x == "rs") {
                for line in std::fs::read_to_string(&p).unwrap().lines() {
                    let words: Vec<&str> = line.split_whitespace().collect();
                    let at = words.iter().position(|w| ["struct", "enum", "trait"].contains(w));
                    let Some(name) = at.and_then(|i| words.get(i + 1)) else { continue };
                    let name: String = name.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
                    if name.starts_with(|c: char| c.is_ascii_uppercase()) && name != "Params" {
                        seen.entry(name).or_default().push(p.display().to_string());
                    }
                }
            }
        }
    }
    let mut seen = BTreeMap::new();
    walk(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"), &mut seen);
    let twice: Vec<_> = seen.iter().filter(|(_, at)| at.len() > 1).collect();
    assert!(twice.is_empty(), "defined more than once: {twice:?}");
    for name in ["SarlLearner", "SarsaLearner", "ClaimVerdict", "DiffVerdict", "StageVerdict", "MaskedVictim"] {
        assert!(seen.contains_key(name), "{name} is gone: update this test");
    }
}
