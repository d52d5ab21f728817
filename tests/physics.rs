//! `repro bench physics`: the candidates' physics and the screen that picks
//! the solver setting (docs/performance.md, "Choosing the solver setting"). The
//! physics columns are exact, so the verdicts are the same on any machine.

mod common;

#[test]
fn the_screen_passes_v3_and_the_candidate_and_says_why_others_fail() {
    let victim = common::runs::root().join("assets/victims/paper/flat.safetensors");
    let args = ["bench", "physics", "--reps", "1", "--speed-steps", "10", "--episodes", "10", "--victim", victim.to_str().unwrap()];
    let o = common::runs::repro(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let verdict = |name: &str| {
        let row = out.lines().find(|l| l.starts_with(&format!("| {name} |"))).unwrap_or_else(|| panic!("no row {name}:\n{out}"));
        row.trim_end_matches(" |").rsplit(" | ").next().unwrap().to_string()
    };
    assert_eq!(verdict("v3: 4 iterations"), "passes");
    assert_eq!(verdict("1 iteration, 2 PGS"), "passes");
    assert_eq!(verdict("1 iteration"), "fails: standing height, gait drift");
    assert!(verdict("dt 5 ms x 2, 2 iterations").ends_with("physics step"), "{out}");
}
