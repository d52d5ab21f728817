//! The spec harness: every spec at smoke scale against its golden manifest
//! and results (insta snapshots in golden/), determinism across thread
//! counts, `repro diff`, cache verification, and spec errors.
//!
//! Goldens are updated deliberately: `INSTA_UPDATE=always cargo test --release --test specs`
//! (or `cargo insta review`), after checking that the change is wanted.

mod common;

use agmr_repro::nn::io;
use agmr_repro::spec;

use common::runs::{modified_smoke, read, remove, repro, root, run_spec, spec_path, text, tmp};
use std::process::Command;

/// A stage whose key is unchanged must have unchanged outputs: otherwise
/// result-bearing code changed without a bump of `stage::CODE_VERSION`, and
/// stored stages of the old code would be reused by `repro run`.
fn check_code_version(name: &str, manifest: &str) {
    let golden = root().join("golden").join(format!("{name}.smoke.manifest.snap"));
    let Ok(text) = std::fs::read_to_string(&golden) else { return };
    let body = text.splitn(3, "---\n").nth(2).unwrap_or("");
    let Ok(old) = ron::from_str::<agmr_repro::stage::Manifest>(body) else { return };
    let new: agmr_repro::stage::Manifest = ron::from_str(manifest).unwrap();
    for o in &old.stages {
        if let Some(n) = new.stages.iter().find(|n| n.key == o.key) {
            assert_eq!(
                n.outputs, o.outputs,
                "{name}: stage {} has the golden key but other outputs: the code changed its results; bump the part of agmr_repro::stage::CODE_VERSION for its kind, then update the goldens",
                o.name
            );
        }
    }
}

const SPECS: [&str; 12] =
    ["table1", "table2", "table2x", "fig1", "fig3", "fig4", "fig5", "fig6", "smoke", "sensitivity", "maturity", "physics"];

/// SPECS lists every spec of specs/, so none escapes the goldens.
#[test]
fn every_spec_file_is_checked() {
    let mut files: Vec<String> = std::fs::read_dir(root().join("specs"))
        .unwrap()
        .filter_map(|e| e.unwrap().file_name().to_str()?.strip_suffix(".ron").map(String::from))
        .collect();
    files.sort();
    let mut listed: Vec<String> = SPECS.iter().map(|s| s.to_string()).collect();
    listed.sort();
    assert_eq!(files, listed, "specs/ and SPECS differ");
}

/// Every learner on the PPO core (victim, AGMR adversary, SA-RL, PA-AD, the
/// defence) logs the same diagnostics, the rollouts' torque RMS and the
/// update's clip fraction, and robust Sarsa the torque RMS; the pinned curve
/// leaves the diagnostics out, but for the AGMR adversary's clip fraction, a
/// column of its curve from the first.
fn check_diagnostics(run: &std::path::Path) {
    for dir in std::fs::read_dir(run.join("stages")).unwrap().map(|e| e.unwrap().path()) {
        let record = read(&dir.join("stage.ron"));
        let kind = record.lines().find_map(|l| l.trim().strip_prefix("kind: ")).unwrap().trim_end_matches(',').to_string();
        let columns: &[&str] = match kind.as_str() {
            "TrainVictim" | "TrainAdversary" | "TrainSarl" | "TrainPaad" | "Defend" => &["torque_rms", "clip_frac"],
            "TrainSarsa" => &["torque_rms"],
            _ => continue,
        };
        let header = |file: &str| read(&dir.join(file)).lines().next().unwrap().split(',').map(String::from).collect::<Vec<_>>();
        let (log, curve) = (header("log.csv"), header("curve.csv"));
        for &column in columns {
            assert!(log.iter().any(|c| c == column), "{}: no {column} in its log: {log:?}", dir.display());
        }
        assert!(!curve.iter().any(|c| c == "torque_rms"), "{}: torque_rms in its curve", dir.display());
        assert_eq!(curve.iter().any(|c| c == "clip_frac"), kind == "TrainAdversary", "{}: {curve:?}", dir.display());
    }
}

#[test]
fn every_spec_matches_its_smoke_golden() {
    for name in SPECS {
        let out = tmp(&format!("golden-{name}"));
        run_spec(&spec_path(name), &out, 2, &[]);
        check_code_version(name, &read(&out.join("manifest.ron")));
        insta::with_settings!({ snapshot_path => root().join("golden"), prepend_module_to_snapshot => false, omit_expression => true }, {
            insta::assert_snapshot!(format!("{name}.smoke.manifest"), read(&out.join("manifest.ron")));
            insta::assert_snapshot!(format!("{name}.smoke.results"), read(&out.join("results.ron")));
        });
        check_diagnostics(&out);
        // Figures as SVG and PNG, tables as Markdown and LaTeX.
        assert!(out.join("table.md").exists() && out.join("table.tex").exists(), "{name}: no table");
        if name.starts_with("fig") {
            for ext in ["svg", "png"] {
                let f = out.join(format!("{name}.{ext}"));
                assert!(std::fs::metadata(&f).map(|m| m.len() > 1000).unwrap_or(false), "{name}: no {}", f.display());
            }
        }
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn manifests_do_not_depend_on_threads_and_diff_says_identical() {
    let (a, b) = (tmp("threads-1"), tmp("threads-2"));
    run_spec(&spec_path("smoke"), &a, 1, &[]);
    run_spec(&spec_path("smoke"), &b, 2, &[]);
    assert_eq!(read(&a.join("manifest.ron")), read(&b.join("manifest.ron")));
    assert_eq!(read(&a.join("results.ron")), read(&b.join("results.ron")));
    let d = repro(&["diff", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(d.status.success());
    assert_eq!(String::from_utf8_lossy(&d.stdout).trim(), "identical");
    // The committed golden passes --check (the README's reviewer path).
    let c = repro(&["run", spec_path("smoke").to_str().unwrap(), "--out", b.to_str().unwrap(), "--threads", "2", "-q", "--check"]);
    assert!(c.status.success(), "--check failed:\n{}", String::from_utf8_lossy(&c.stderr));
    remove([a, b]);
}

#[test]
fn a_changed_hyper_parameter_changes_the_result_and_diff_names_the_first_divergence() {
    let base = tmp("change-base");
    run_spec(&spec_path("smoke"), &base, 2, &[]);

    // A victim PPO setting: the first stage to differ is the victim's training.
    let d1 = tmp("change-clip");
    let s1 = modified_smoke(&d1, "clip: 0.2,", "clip: 0.25,");
    let out1 = d1.join("run");
    run_spec(&s1, &out1, 2, &[]);
    assert_ne!(read(&base.join("results.ron")), read(&out1.join("results.ron")), "changing victim.ppo.clip left results.ron unchanged");
    let d = repro(&["diff", base.to_str().unwrap(), out1.to_str().unwrap()]);
    assert_eq!(d.status.code(), Some(1));
    let text = String::from_utf8_lossy(&d.stdout);
    assert!(text.contains("clip: 0.2") && text.contains("clip: 0.25"), "diff does not name the spec value:\n{text}");
    assert!(text.contains("first stage whose outputs differ: train-victim-flat"), "{text}");
    assert!(text.contains("first differing tensor"), "{text}");

    // --check against the original golden fails with a readable diff.
    let golden = d1.join("golden");
    std::fs::create_dir_all(&golden).unwrap();
    for w in ["manifest", "results"] {
        std::fs::copy(root().join("golden").join(format!("smoke.smoke.{w}.snap")), golden.join(format!("smoke.smoke.{w}.snap"))).unwrap();
    }
    let c = repro(&["run", s1.to_str().unwrap(), "--out", out1.to_str().unwrap(), "-q", "--check"]);
    assert!(!c.status.success(), "--check passed on a changed spec");
    let err = String::from_utf8_lossy(&c.stderr);
    assert!(err.contains("--check failed") && err.contains("- golden, + this run") && err.contains("\n-") && err.contains("\n+"), "{err}");

    // An FGSM setting, which the AGMR adversary does not read: its stage is
    // the same in both runs, the FGSM evaluations change, and diff names the
    // first step and state dimension of the first differing rollout.
    let d2 = tmp("change-attack");
    let s2 = modified_smoke(&d2, "grad_start_std: 0.001,", "grad_start_std: 0.01,");
    let out2 = d2.join("run");
    run_spec(&s2, &out2, 2, &[]);
    let adversary = |run: &std::path::Path| read(&run.join("stages/train-adversary-flat/stage.ron"));
    assert_eq!(adversary(&base), adversary(&out2), "an FGSM setting changed the AGMR adversary's stage");
    let d = repro(&["diff", base.to_str().unwrap(), out2.to_str().unwrap()]);
    assert_eq!(d.status.code(), Some(1));
    let text = String::from_utf8_lossy(&d.stdout);
    assert!(text.contains("first stage whose outputs differ: eval-flat-original-fgsm-0.125"), "{text}");
    assert!(
        text.contains("rollout.bin differs") && text.contains("state dimension") && text.contains("A = ") && text.contains("B = "),
        "{text}"
    );

    // A setting the adversary's file records though its weights do not
    // depend on it (its Bernoulli head has no std): diff says so.
    let d3 = tmp("change-metadata");
    let s3 = modified_smoke(&d3, "init_std: 1.0,              // unused", "init_std: 0.9,              // unused");
    let out3 = d3.join("run");
    run_spec(&s3, &out3, 2, &[]);
    let d = repro(&["diff", base.to_str().unwrap(), out3.to_str().unwrap()]);
    assert_eq!(d.status.code(), Some(1));
    let text = String::from_utf8_lossy(&d.stdout);
    assert!(text.contains("first stage whose outputs differ: train-adversary-flat") && text.contains("the metadata differs"), "{text}");
    for d in [base, d1, d2, d3] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_corrupted_stage_output_is_detected_and_recomputed() {
    let out = tmp("corrupt");
    run_spec(&spec_path("smoke"), &out, 2, &[]);
    let manifest = read(&out.join("manifest.ron"));
    // A second run reuses every stage.
    let o = run_spec(&spec_path("smoke"), &out, 2, &[]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("stages: 11, reused: 11"), "{stdout}");
    // Flip one byte of the victim's weights and of an evaluation summary.
    for f in ["stages/train-victim-flat/policy.safetensors", "stages/eval-flat-defended-agmr-0.125/summary.ron"] {
        let p = out.join(f);
        let mut b = std::fs::read(&p).unwrap();
        let i = b.len() - 3;
        b[i] ^= 0x01;
        std::fs::write(&p, b).unwrap();
    }
    let o = run_spec(&spec_path("smoke"), &out, 2, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("stage train-victim-flat: stored policy.safetensors failed verification"), "{err}");
    assert!(err.contains("stage eval-flat-defended-agmr-0.125: stored summary.ron failed verification"), "{err}");
    assert_eq!(read(&out.join("manifest.ron")), manifest, "the recomputed run differs");
    let _ = std::fs::remove_dir_all(&out);
}

/// Runs `repro run` on `text` as a spec file; returns (exit code, stderr).
fn bad_spec(name: &str, text: &str) -> (Option<i32>, String) {
    let d = tmp(&format!("bad-{name}"));
    let p = d.join(format!("{name}.ron"));
    std::fs::write(&p, text).unwrap();
    let o = repro(&["run", p.to_str().unwrap(), "--out", d.join("run").to_str().unwrap(), "-q"]);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    let _ = std::fs::remove_dir_all(&d);
    assert!(!err.contains("panicked"), "{err}");
    (o.status.code(), err)
}

#[test]
fn malformed_specs_are_errors_with_file_line_col() {
    let good = read(&spec_path("smoke"));
    let line_of = |needle: &str| good[..good.find(needle).unwrap()].matches('\n').count() + 1;
    // An unknown field.
    let (code, err) = bad_spec("unknown", &good.replacen("        clip: 0.2,", "        clip: 0.2,\n        clipp: 0.3,", 1));
    assert_eq!(code, Some(2));
    let l = line_of("        clip: 0.2,") + 1;
    assert!(err.contains(&format!("unknown.ron:{l}:")) && err.contains("clipp"), "{err}");
    // A syntax error.
    let (code, err) = bad_spec("syntax", &good.replacen("seed: 0,", "seed: 0,,", 1));
    assert_eq!(code, Some(2));
    assert!(err.contains(&format!("syntax.ron:{}:", line_of("seed: 0,"))), "{err}");
    // A bad value, located at its field.
    let (code, err) = bad_spec("value", &good.replacen("eps: [0.125]", "eps: [0.125, 0.1]", 1));
    assert_eq!(code, Some(2));
    assert!(err.contains(&format!("value.ron:{}:", line_of("eps: [0.125]"))) && err.contains("increasing"), "{err}");
    // An unknown attack.
    let (code, err) = bad_spec("attack", &good.replacen("\"fgsm\"", "\"fgsmm\"", 1));
    assert_eq!(code, Some(2));
    assert!(err.contains("attack.ron:") && err.contains("unknown attack \"fgsmm\""), "{err}");
    // The sensitivity study's settings: a unit listed twice, a snapshot of a
    // terrain the spec does not have, a PerDim budget of the wrong length.
    let sens = read(&spec_path("sensitivity"));
    let (code, err) = bad_spec("units", &sens.replacen("units: [Normalised, Raw]", "units: [Raw, Normalised, Raw]", 1));
    assert_eq!(code, Some(2));
    assert!(err.contains("units.ron:") && err.contains("at most once"), "{err}");
    let (code, err) = bad_spec("maturity", &sens.replacen("terrains: [flat, hill, obstacle]", "terrains: [flat, obstacle]", 1));
    assert_eq!(code, Some(2));
    assert!(err.contains("maturity.ron:") && err.contains("terrain hill is not one of the spec's terrains"), "{err}");
    let (code, err) = bad_spec("perdim", &sens.replacen("units: [Normalised, Raw]", "units: [Normalised, PerDim([1.0, 2.0])]", 1));
    assert_eq!(code, Some(2));
    assert!(err.contains("perdim.ron:") && err.contains("PerDim needs 34 weights"), "{err}");
    // The budget's units belong to evaluate.units, not to the attack every training shares.
    let (code, err) = bad_spec("eps-units", &sens.replacen("        eps: 0.125,", "        eps: 0.125,\n        eps_units: Raw,", 1));
    assert_eq!(code, Some(2));
    let l = sens[..sens.find("        eps: 0.125,").unwrap()].matches('\n').count() + 2;
    assert!(err.contains(&format!("eps-units.ron:{l}:")) && err.contains("attack.eps_units must stay Normalised"), "{err}");
    // A converged training listed twice, or on a terrain the scale does not have.
    let t2 = read(&spec_path("table2"));
    let conv =
        "converged: Some([(terrain: flat, iterations: 1430), (terrain: hill, iterations: 1070), (terrain: obstacle, iterations: 1320)])";
    let twice = "converged: Some([(terrain: flat, iterations: 1430), (terrain: flat, iterations: 20)])";
    let (code, err) = bad_spec("twice", &t2.replacen(conv, twice, 1));
    assert_eq!(code, Some(2));
    assert!(
        err.contains(&format!("twice.ron:{}:", t2[..t2.find(conv).unwrap()].matches('\n').count() + 1))
            && err.contains("flat is listed twice"),
        "{err}"
    );
    let f1 = read(&spec_path("fig1"));
    let flat_only = "converged: Some([(terrain: flat, iterations: 1430)])";
    assert!(f1.contains(flat_only));
    let (code, err) = bad_spec("where", &f1.replacen(flat_only, "converged: Some([(terrain: hill, iterations: 900)])", 1));
    assert_eq!(code, Some(2));
    assert!(err.contains("where.ron:") && err.contains("hill is not a terrain of the scale"), "{err}");
    // SA-RL, PA-AD and robust Sarsa: the attack without its training stage,
    // the stage without its settings, a bad setting; each error names its own.
    let t2x = read(&spec_path("table2x"));
    let cases = [
        ("sarl", "TrainSarl", "lr_max: 3e-4,", "lr_max: 1e-4,", "sarl.ppo"),
        ("paad", "TrainPaad", "lr_max: 3e-4,", "lr_max: 1e-4,", "paad.ppo"),
        ("sarsa", "TrainSarsa", "reg: 1.0,", "reg: -1.0,", "sarsa.reg must be finite and >= 0"),
    ];
    for (f, stage, good, worse, named) in cases {
        let (code, err) = bad_spec(&format!("{f}stage"), &t2x.replacen(&format!("{stage}, "), "", 1));
        assert_eq!(code, Some(2));
        assert!(err.contains(&format!("{f}stage.ron:")) && err.contains(&format!("attack \"{f}\" needs the {stage} stage")), "{err}");
        let at = t2x.find(&format!("    {f}: Some((")).unwrap();
        let end = at + t2x[at..].find("\n    )),\n").unwrap() + "\n    )),\n".len();
        let (code, err) = bad_spec(&format!("{f}settings"), &format!("{}{}", &t2x[..at], &t2x[end..]));
        assert_eq!(code, Some(2));
        assert!(err.contains(&format!("{f}settings.ron:")) && err.contains(&format!("{stage} needs the spec's {f} settings")), "{err}");
        let bad = format!("{}{}", &t2x[..at], t2x[at..].replacen(good, worse, 1));
        let (code, err) = bad_spec(&format!("{f}value"), &bad);
        assert_eq!(code, Some(2));
        assert!(err.contains(&format!("{f}value.ron:")) && err.contains(named), "{err}");
    }
    // A huge robust Sarsa rollout is refused, naming the field.
    let at = t2x.find("    sarsa: Some((").unwrap();
    let (code, err) = bad_spec("sarsaenvs", &format!("{}{}", &t2x[..at], t2x[at..].replacen("num_envs: 100,", "num_envs: 1000000000,", 1)));
    assert_eq!(code, Some(2));
    assert!(err.contains("sarsaenvs.ron:") && err.contains("sarsa.num_envs") && err.contains("out of bounds"), "{err}");
    // Committed adversaries for a spec that trains none (fig1 has no
    // Defend stage), or an import stage listed in stages.
    let sha = "0".repeat(64);
    let at = "max_steps: Some(40), episodes: Some(2),";
    assert!(f1.contains(at));
    let files = format!("{at} defended_files: Some([(terrain: flat, file: \"../assets/d.safetensors\", sha256: \"{sha}\")]),");
    let (code, err) = bad_spec("nodefend", &f1.replacen(at, &files, 1));
    assert_eq!(code, Some(2));
    assert!(err.contains("nodefend.ron:") && err.contains("defended_files: the spec has no Defend stage to replace"), "{err}");
    let (code, err) = bad_spec("liststage", &good.replacen("Defend, Evaluate", "Defend, ImportDefended, Evaluate", 1));
    assert_eq!(code, Some(2));
    assert!(
        err.contains("liststage.ron:")
            && err.contains("ImportDefended is not listed in stages: list Defend and give a scale defended_files"),
        "{err}"
    );
    // Training seeds: two victims for three chains, no chain, too many, a
    // terrain listed twice; each error names the scale's seeds.
    let seeds = "seeds: Some([(terrain: flat, chains: 3, victims: 3), (terrain: hill, chains: 3, victims: 1), (terrain: obstacle, chains: 3, victims: 1)])";
    assert!(t2.contains(seeds));
    let seeds_line = t2[..t2.find(seeds).unwrap()].matches('\n').count() + 1;
    for (case, with, says) in [
        ("seedvictims", "seeds: Some([(terrain: flat, chains: 3, victims: 2)])", "flat: victims = 2 (1, or one per chain: 3)"),
        ("seedzero", "seeds: Some([(terrain: hill, chains: 0, victims: 1)])", "hill: chains = 0 (1 to 64)"),
        ("seedmany", "seeds: Some([(terrain: hill, chains: 65, victims: 1)])", "hill: chains = 65 (1 to 64)"),
        (
            "seedtwice",
            "seeds: Some([(terrain: flat, chains: 2, victims: 1), (terrain: flat, chains: 3, victims: 1)])",
            "flat is listed twice",
        ),
    ] {
        let (code, err) = bad_spec(case, &t2.replacen(seeds, with, 1));
        assert_eq!(code, Some(2), "{err}");
        assert!(err.contains(&format!("{case}.ron:{seeds_line}:")) && err.contains("scale paper: seeds: ") && err.contains(says), "{err}");
    }
    // A scale's learned terrains: none, one twice, one the scale lacks.
    let sens = read(&spec_path("sensitivity"));
    let learned = "learned_terrains: Some([flat]),";
    let smoke_at = "terrains: Some([flat, hill]),";
    assert!(sens.contains(learned) && sens.contains(smoke_at));
    for (case, text, scale, says) in [
        ("learnednone", sens.replacen(learned, "learned_terrains: Some([]),", 1), "paper", "no terrains"),
        ("learnedtwice", sens.replacen(learned, "learned_terrains: Some([flat, flat]),", 1), "paper", "flat is listed twice"),
        (
            "learnedout",
            sens.replacen(smoke_at, &format!("{smoke_at} learned_terrains: Some([obstacle]),"), 1),
            "smoke",
            "obstacle is not a terrain of the scale",
        ),
    ] {
        let line = text[..text.rfind("learned_terrains: Some([").unwrap()].matches('\n').count() + 1;
        let (code, err) = bad_spec(case, &text);
        assert_eq!(code, Some(2), "{err}");
        assert!(err.contains(&format!("{case}.ron:{line}:")) && err.contains(&format!("scale {scale}: learned_terrains: {says}")), "{err}");
    }
    // A scale's victims: none, or a control where nothing defends.
    let f5 = read(&spec_path("fig5"));
    let only = "victims: Some([Original, Defended]),";
    assert!(f5.contains(only));
    let only_line = f5[..f5.find(only).unwrap()].matches('\n').count() + 1;
    let (code, err) = bad_spec("novictims", &f5.replacen(only, "victims: Some([]),", 1));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains(&format!("novictims.ron:{only_line}:")) && err.contains("scale paper-committed: victims: no victims"), "{err}");
    let (code, err) = bad_spec("nodefence", &f1.replacen(at, &format!("{at} victims: Some([Original, Control(Clean)]),"), 1));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("nodefence.ron:") && err.contains("victims: the Defended and Control victims need the Defend stage"), "{err}");
    // A scale that does not exist.
    let noscale = tmp("noscale");
    let o = repro(&["run", spec_path("smoke").to_str().unwrap(), "--scale", "huge", "--out", noscale.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no scale \"huge\""));
    remove([noscale]);
}

/// A converged terrain trains its victim exactly as long as it took to
/// converge at the paper scale; the others keep `iterations`, and a scale
/// that sets `victim_iterations` sets every terrain.
#[test]
fn the_paper_scale_trains_each_victim_to_its_convergence() {
    use agmr_repro::terrain::TerrainKind;
    let l = spec::load(&spec_path("table2")).unwrap();
    let paper = l.resolve("paper").unwrap();
    assert_eq!(paper.victim.train_config(0, TerrainKind::Flat).iterations, 1430);
    assert_eq!(paper.victim.train_config(0, TerrainKind::Hill).iterations, 1070);
    assert_eq!(paper.victim.train_config(0, TerrainKind::Obstacle).iterations, 1320);
    // A terrain without a converged training keeps `iterations`.
    let mut victim = paper.victim.clone();
    victim.converged.retain(|c| c.terrain != TerrainKind::Obstacle);
    assert_eq!(victim.train_config(0, TerrainKind::Obstacle).iterations, victim.iterations);
    let smoke = l.resolve("smoke").unwrap();
    assert!(TerrainKind::ALL.iter().all(|&t| smoke.victim.train_config(0, t).iterations == 2));
}

/// The paper scale's training seeds add chains and leave chain 0 alone:
/// every stage of the plan without seeds is in the seeded graph under its
/// name with the same config and inputs (so the same key), chain k trains
/// with seed k, hill's three adversaries attack its one victim, and an
/// evaluation of a shared victim under an attack no chain trained exists once.
#[test]
fn training_seeds_add_chains_and_keep_chain_zero() {
    use agmr_repro::stage::{graph, StageConfig};
    let seeded = spec::load(&spec_path("table2")).unwrap().resolve("paper").unwrap();
    assert_eq!(seeded.seeds.len(), 3, "table2's paper scale names three terrains' seeds");
    let mut one = seeded.clone();
    one.seeds.clear();
    let (g1, g3) = (graph(&one), graph(&seeded));
    let find = |name: &str| g3.iter().find(|d| d.name == name);
    let cfg = |c: &StageConfig| ron::to_string(c).unwrap();
    for d in g1.iter().filter(|d| !d.name.starts_with("render-")) {
        let s = find(&d.name).unwrap_or_else(|| panic!("{}: not in the seeded graph", d.name));
        assert_eq!(cfg(&s.config), cfg(&d.config), "{}: chain 0's config changed", d.name);
        assert_eq!(s.victim().ok(), d.victim().ok(), "{}: chain 0's victim changed", d.name);
        assert_eq!(s.attacker().ok(), d.attacker().ok(), "{}: chain 0's attacker changed", d.name);
    }
    for k in 1..3u64 {
        let name = format!("train-victim-flat-s{k}");
        let StageConfig::TrainVictim { train } = &find(&name).unwrap_or_else(|| panic!("no {name}")).config else { panic!("{name}") };
        assert_eq!((train.seed, train.iterations), (k, 1430), "{name}: seed k, seed 0's training length");
        let adv = find(&format!("train-adversary-hill-s{k}")).unwrap();
        assert_eq!(adv.victim().unwrap(), "train-victim-hill", "hill's chains share its victim");
        let StageConfig::TrainAdversary { seed, .. } = &adv.config else { panic!("{}", adv.name) };
        assert_eq!(*seed, k);
        assert_eq!(find(&format!("train-adversary-flat-s{k}")).unwrap().victim().unwrap(), format!("train-victim-flat-s{k}"));
        let agmr = find(&format!("eval-hill-original-agmr-0.125-s{k}")).unwrap();
        assert_eq!(
            (agmr.victim().unwrap(), agmr.attacker().unwrap()),
            ("train-victim-hill", format!("train-adversary-hill-s{k}").as_str())
        );
        assert!(find(&format!("eval-hill-original-pgd-0.125-s{k}")).is_none(), "hill's victim under PGD is evaluated once");
        assert_eq!(find(&format!("eval-flat-original-pgd-0.125-s{k}")).unwrap().victim().unwrap(), format!("train-victim-flat-s{k}"));
    }
    assert!(find("train-victim-hill-s1").is_none() && find("train-victim-flat-s3").is_none());
    // 11 evaluations per flat chain, 10 shared + 3 AGMR on hill and obstacle.
    let evals = g3.iter().filter(|d| d.name.starts_with("eval-")).count();
    assert_eq!(evals, 3 * 11 + 2 * (10 + 3));
}

/// With several training chains, results.ron decides each claim per chain
/// and once from all chains together: the pooled estimate is the mean of
/// the chains' estimates and the pooled fall test counts every chain's
/// discordant episodes.
#[test]
fn claims_are_decided_per_chain_and_pooled_over_chains() {
    let d = tmp("pooled");
    let seeds =
        "(terrain: flat, chains: 2, victims: 2), (terrain: hill, chains: 2, victims: 1), (terrain: obstacle, chains: 2, victims: 1)";
    let t = read(&spec_path("table2"));
    let from = "max_steps: Some(40), episodes: Some(2), rollout_episodes: Some(1),";
    assert_eq!(t.matches(from).count(), 1);
    std::fs::create_dir_all(d.join("specs")).unwrap();
    let spec = d.join("specs/table2.ron");
    std::fs::write(&spec, t.replacen(from, &format!("{from} seeds: Some([{seeds}]),"), 1)).unwrap();
    let out = d.join("run");
    run_spec(&spec, &out, 2, &[]);
    // results.json: results.ron's twin, for readers without RON.
    let r: serde_json::Value = serde_json::from_str(&read(&out.join("results.json"))).unwrap();
    let claims = r["claims"].as_array().unwrap();
    let of = |chain: u64, pooled: u64| {
        let c = claims.iter().find(|c| c["chain"].as_u64().unwrap_or(0) == chain && c["pooled"].as_u64().unwrap_or(0) == pooled);
        c.unwrap_or_else(|| panic!("no claim of chain {chain}, pooled {pooled}: {claims:?}"))["comparisons"].as_array().unwrap().clone()
    };
    let (c0, c1, both) = (of(0, 0), of(1, 0), of(0, 2));
    assert_eq!(claims.len(), 3, "one claim, for chain 0, chain 1 and pooled");
    assert_eq!((c0.len(), c1.len()), (both.len(), both.len()));
    let mut differ = false;
    for ((x0, x1), p) in c0.iter().zip(&c1).zip(&both) {
        let e = |x: &serde_json::Value| x["estimate"].as_f64().unwrap();
        if p["quantity"] == "F" {
            let n = |x: &serde_json::Value, i: usize| x["discordant"][i].as_u64().unwrap();
            assert_eq!((n(p, 0), n(p, 1)), (n(x0, 0) + n(x1, 0), n(x0, 1) + n(x1, 1)), "{p}");
        } else {
            // To the last bit in results.ron; serde_json's default float
            // parser may miss the nearest f64 by an ulp.
            let want = (e(x0) + e(x1)) / 2.0;
            let scale = e(x0).abs().max(e(x1).abs());
            assert!((e(p) - want).abs() <= 4.0 * f64::EPSILON * scale, "{p}: want {want}");
            differ |= x0["interval"] != p["interval"];
        }
    }
    assert!(differ, "the pooled intervals are not chain 0's");
    let _ = std::fs::remove_dir_all(&d);
}

/// The defence's controls, named as victims, are trained as Defend stages
/// of their own from the victim alone (no adversary) and evaluated under
/// every attack like the defence; the run completes with their rows.
#[test]
fn the_defences_controls_train_from_the_victim_and_are_evaluated() {
    use agmr_repro::stage::{graph, StageConfig};
    let d = tmp("controls");
    let spec = modified_smoke(&d, "victims: [Original, Defended],", "victims: [Original, Defended, Control(Clean), Control(Random)],");
    let plan = spec::load(&spec).unwrap().resolve("smoke").unwrap();
    let g = graph(&plan);
    let find = |n: &str| g.iter().find(|s| s.name == n).unwrap_or_else(|| panic!("no stage {n}"));
    for (name, control) in [("control-clean-flat", "Clean"), ("control-random-flat", "Random")] {
        let s = find(name);
        assert_eq!((s.victim().unwrap(), s.attacker().ok()), ("train-victim-flat", None), "{name} reads the victim alone");
        let StageConfig::Defend { defense, .. } = &s.config else { panic!("{name} is not a Defend stage") };
        assert_eq!(format!("{:?}", defense.control), format!("Some({control})"));
    }
    let agmr = find("eval-flat-control-random-agmr-0.125");
    assert_eq!((agmr.victim().unwrap(), agmr.attacker().unwrap()), ("control-random-flat", "train-adversary-flat"));
    let out = d.join("run");
    run_spec(&spec, &out, 2, &[]);
    let results = read(&out.join("results.ron"));
    for v in ["Control(Clean)", "Control(Random)"] {
        assert!(results.matches(&format!("victim: {v},")).count() >= 2, "{v}: {results}");
    }
    // The defence is compared with each control in a family of its own:
    // its drop against the control's, per attack.
    // Fig. 5 gives each control a column of drops, and every victim's
    // realised perturbation in raw units, the one unit they share.
    let fig5 = read(&out.join("fig5.md"));
    let header = "| method | original | AGMR-defended | clean fine-tune (control) | random fine-tune (control) |";
    assert_eq!(fig5.matches(header).count(), 2, "{fig5}");
    assert!(fig5.contains("### Fig. 5, flat: realised perturbation per attacked step in raw units (smoke scale)"), "{fig5}");
    let r: serde_json::Value = serde_json::from_str(&read(&out.join("results.json"))).unwrap();
    let attacks = r["evaluations"].as_array().unwrap().iter().filter(|e| e["victim"] == "Defended" && e["attack"] != "none").count();
    for (control, how) in [("control-clean", "on clean observations"), ("control-random", "under random noise")] {
        let c = r["claims"].as_array().unwrap().iter().find(|c| c["claim"].as_str().unwrap().contains(how));
        let c = c.unwrap_or_else(|| panic!("no family against {control}: {}", r["claims"]));
        let cmp = c["comparisons"].as_array().unwrap();
        assert_eq!(cmp.len(), attacks, "{control}: one comparison per attack");
        assert!(cmp.iter().all(|x| x["a"] == "defended" && x["b"] == control && x["quantity"]["Drop"][0].is_string()), "{c}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// Table 1 is rendered from the same configuration the other specs run with.
#[test]
fn every_spec_uses_table1s_hyper_parameters() {
    let t1 = spec::load(&spec_path("table1")).unwrap();
    for scale in spec::REQUIRED_SCALES {
        let base = t1.resolve(scale).unwrap();
        for name in SPECS {
            let l = spec::load(&spec_path(name)).unwrap();
            let p = l.resolve(scale).unwrap();
            // The physics check trains under a candidate solver setting for
            // its own length; the rest of its victim settings are table1's.
            if name == "physics" {
                let (env, want) = (&p.victim.env, &base.victim.env);
                assert!(
                    env.solver_iterations != want.solver_iterations || env.passes != want.passes,
                    "physics at {scale}: no candidate setting"
                );
                let same = agmr_repro::env::EnvConfig { solver_iterations: want.solver_iterations, passes: want.passes, ..env.clone() };
                assert_eq!(&same, want, "physics at {scale}: env differs from table1's beyond the solver setting");
                assert_eq!(p.victim.ppo, base.victim.ppo, "physics at {scale}: victim PPO differs from table1's");
            } else if p.has(spec::StageKind::TrainVictim) && p.victim_files.is_none() {
                // Victim training settings matter only where the victims are trained.
                // A scale lists the converged trainings of its own terrains only.
                let mut want = base.victim.clone();
                want.converged.retain(|c| p.terrains.contains(&c.terrain));
                assert_eq!(p.victim, want, "{name} at {scale}: victim differs from table1's");
            } else {
                assert_eq!(p.victim.env, base.victim.env, "{name} at {scale}: env differs from table1's");
                assert_eq!(p.victim.ppo, base.victim.ppo, "{name} at {scale}: victim PPO differs from table1's");
            }
            assert_eq!(p.adversary, base.adversary, "{name} at {scale}: adversary differs from table1's");
            assert_eq!(p.defense, base.defense, "{name} at {scale}: defense differs from table1's");
            // The oracle mask is a setting of AGMR's fixed-mask attacks only (sensitivity).
            let attack = agmr_repro::attack::AttackConfig { agmr_oracle: base.attack.agmr_oracle.clone(), ..p.attack.clone() };
            assert_eq!(attack, base.attack, "{name} at {scale}: attack differs from table1's");
            assert_eq!(p.seed, base.seed, "{name} at {scale}: seed differs from table1's");
        }
    }
}

/// The smoke manifest of another machine (qemu -cpu Nehalem: no AVX, no FMA)
/// and of the other build profile (debug <-> release) equals the native one.
#[test]
fn smoke_manifest_same_on_nehalem_and_in_the_other_profile() {
    let native = tmp("cpu-native");
    run_spec(&spec_path("smoke"), &native, 2, &[]);
    let want = read(&native.join("manifest.ron"));
    let q = tmp("cpu-nehalem");
    let spec = spec_path("smoke");
    common::run(&common::repro(), &["--version"], true);
    common::run(
        &common::repro(),
        &["run", spec.to_str().unwrap(), "--scale", "smoke", "--out", q.to_str().unwrap(), "--threads", "2", "-q"],
        true,
    );
    assert_eq!(read(&q.join("manifest.ron")), want, "native vs qemu -cpu {}", common::OTHER_CPU);
    let other = common::repro_other_profile();
    let p = tmp("cpu-profile");
    common::run(&other, &["run", spec.to_str().unwrap(), "--scale", "smoke", "--out", p.to_str().unwrap(), "--threads", "1", "-q"], false);
    assert_eq!(read(&p.join("manifest.ron")), want, "debug vs release");
    let d = repro(&["diff", native.to_str().unwrap(), q.to_str().unwrap()]);
    assert_eq!(String::from_utf8_lossy(&d.stdout).trim(), "identical");
    for d in [native, q, p] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// The resolved plan of every spec at every scale, by sha256: a change of any
/// spec value, at any scale, fails here until the golden is updated.
/// Table 1 names each setting as the spec spells it (each method's under
/// its name) and shows a choice by its variant's name, never as `()`.
#[test]
fn table1_names_every_setting_as_the_spec_does() {
    let out = tmp("table1-names");
    run_spec(&spec_path("table1"), &out, 1, &[]);
    let t = read(&out.join("table.md"));
    for row in [
        "| attack.agmr.scale | 0.1 |",
        "| attack.agmr.beta | Paper |",
        "| attack.eotpgd.noise | Observation |",
        "| attack.mifgsm.decay | 1.0 |",
        "| evaluate.victims | [Original] |",
    ] {
        assert!(t.contains(row), "no row {row:?} in Table 1:\n{t}");
    }
    assert!(!t.contains("| () |") && !t.contains("agmr_scale"), "Table 1 shows a unit or a key-form name:\n{t}");
    remove([&out]);
}

#[test]
fn every_plan_at_every_scale_matches_its_golden_hash() {
    let mut lines = String::new();
    for name in SPECS {
        let l = spec::load(&spec_path(name)).unwrap();
        for scale in l.spec().scales.keys() {
            let plan = l.resolve(scale).unwrap();
            lines.push_str(&format!("{name} {scale} {}\n", agmr_repro::hash::sha256_bytes(plan.canonical().as_bytes())));
        }
    }
    insta::with_settings!({ snapshot_path => root().join("golden"), prepend_module_to_snapshot => false, omit_expression => true }, {
        insta::assert_snapshot!("plans", lines);
    });
}

/// A scale's `victim_files` replaces victim training by the committed file,
/// checked by its sha256: the run uses exactly those bytes, and refuses a
/// changed file (naming the stage and the file) or a spec that leaves a
/// terrain out (naming the spec's line).
#[test]
fn a_committed_victim_is_imported_by_its_sha256() {
    let d = tmp("import");
    let assets = d.join("assets");
    std::fs::create_dir_all(&assets).unwrap();
    let victim = assets.join("flat.safetensors");
    std::fs::copy(root().join("assets/victims/flat.safetensors"), &victim).unwrap();
    let sha = agmr_repro::hash::sha256_file(&victim).unwrap();
    let from = "max_steps: Some(40), episodes: Some(2), rollout_episodes: Some(1),";
    let entry =
        format!("{from}\n            victim_files: Some([(terrain: flat, file: \"../assets/flat.safetensors\", sha256: \"{sha}\")]),");
    let spec = modified_smoke(&d, from, &entry);
    let out = d.join("run");
    run_spec(&spec, &out, 2, &[]);
    let m: agmr_repro::stage::Manifest = ron::from_str(&read(&out.join("manifest.ron"))).unwrap();
    assert!(m.stages.iter().all(|s| s.name != "train-victim-flat"), "the victim was trained anyway");
    let imp = m.stages.iter().find(|s| s.name == "import-victim-flat").expect("an import stage");
    assert_eq!(imp.outputs[0].sha256, sha, "the imported policy is not the committed file");
    // Every stage that needs the victim reads the imported one.
    for s in
        m.stages.iter().filter(|s| s.name.starts_with("train-adversary") || s.name.starts_with("defend") || s.name.contains("-original-"))
    {
        assert_eq!(s.inputs[0].stage, "import-victim-flat", "{} reads {}", s.name, s.inputs[0].stage);
    }
    // The committed victim walks: the clean evaluation has no fall in 40 steps.
    let clean: agmr_repro::artifacts::EvalOutput = ron::from_str(&read(&out.join("stages/eval-flat-original-none/summary.ron"))).unwrap();
    assert_eq!(clean.row.f, 0);

    // A changed file is refused, by stage and file.
    let mut b = std::fs::read(&victim).unwrap();
    let i = b.len() - 5;
    b[i] ^= 0x01;
    std::fs::write(&victim, b).unwrap();
    let o = repro(&["run", spec.to_str().unwrap(), "--scale", "smoke", "--out", out.to_str().unwrap(), "-q", "--fresh"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("stage import-victim-flat")
            && err.contains("flat.safetensors has sha256")
            && err.contains("refusing a changed victim"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");

    // A terrain without a file is a located spec error.
    let text =
        read(&spec).replace(&format!("Some([(terrain: flat, file: \"../assets/flat.safetensors\", sha256: \"{sha}\")])"), "Some([])");
    let (code, err) = bad_spec("nofile", &text);
    assert_eq!(code, Some(2));
    assert!(err.contains("nofile.ron:") && err.contains("no file for terrain flat"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

/// A scale's `adversary_files` and `defended_files` replace adversary
/// training and the defence by committed files, as `victim_files` does for
/// the victims: a run that imports a smoke run's victim, adversary and
/// final defence checkpoint gives every evaluation the trained run gave, bit
/// for bit. An import refuses a changed file, an adversary trained against
/// another victim or with other settings, and a defence checkpoint before
/// its last iteration, each naming the stage, the scale's field and the file.
#[test]
fn committed_adversaries_and_defences_give_the_trained_runs_evaluations() {
    let d = tmp("import-all");
    let trained = d.join("trained");
    run_spec(&spec_path("smoke"), &trained, 1, &[]);
    let assets = d.join("assets");
    std::fs::create_dir_all(&assets).unwrap();
    let stage = |s: &str| trained.join("stages").join(s);
    for (from, to) in [
        (stage("train-victim-flat").join("policy.safetensors"), "victim"),
        (stage("train-adversary-flat").join("adversary.safetensors"), "adversary"),
        (stage("defend-flat").join("ckpt/iter-000002.safetensors"), "defended"),
        (stage("defend-flat").join("ckpt/iter-000001.safetensors"), "defended-1"),
        (root().join("assets/victims/flat.safetensors"), "other-victim"),
    ] {
        std::fs::copy(from, assets.join(format!("{to}.safetensors"))).unwrap();
    }
    let sha = |f: &str| agmr_repro::hash::sha256_file(&assets.join(format!("{f}.safetensors"))).unwrap();
    let entry = |field: &str, f: &str| {
        format!("\n            {field}: Some([(terrain: flat, file: \"../assets/{f}.safetensors\", sha256: \"{}\")]),", sha(f))
    };
    let from = "max_steps: Some(40), episodes: Some(2), rollout_episodes: Some(1),";
    let files = |v: &str, a: &str, def: &str| {
        format!("{from}{}{}{}", entry("victim_files", v), entry("adversary_files", a), entry("defended_files", def))
    };
    let spec = modified_smoke(&d, from, &files("victim", "adversary", "defended"));
    let imported = d.join("imported");
    run_spec(&spec, &imported, 1, &[]);
    let manifest = |run: &std::path::Path| -> agmr_repro::stage::Manifest { ron::from_str(&read(&run.join("manifest.ron"))).unwrap() };
    let (t, i) = (manifest(&trained), manifest(&imported));
    let names: Vec<&str> = i.stages.iter().map(|s| s.name.as_str()).collect();
    for n in ["import-victim-flat", "import-adversary-flat", "import-defended-flat"] {
        assert!(names.contains(&n), "no stage {n} in {names:?}");
    }
    assert!(!names.iter().any(|n| n.starts_with("train-") || n.starts_with("defend-")), "trained anyway: {names:?}");
    let outputs = |m: &agmr_repro::stage::Manifest, n: &str| m.stages.iter().find(|s| s.name == n).unwrap().outputs.clone();
    let defended = agmr_repro::hash::sha256_file(&stage("defend-flat").join("policy.safetensors")).unwrap();
    assert_eq!(outputs(&i, "import-defended-flat")[0].sha256, defended, "the imported defence's policy is not the Defend stage's");
    let evals: Vec<&str> = t.stages.iter().filter(|s| s.name.starts_with("eval-")).map(|s| s.name.as_str()).collect();
    assert_eq!(evals.len(), 6);
    for n in evals {
        assert_eq!(outputs(&i, n), outputs(&t, n), "{n} differs between the trained and the imported run");
    }
    let o = repro(&["audit", imported.to_str().unwrap(), "--threads", "1"]);
    assert!(o.status.success(), "{}", text(&o));

    let refused = |text: String, want: &[&str]| {
        std::fs::write(&spec, text).unwrap();
        let out = d.join("refused");
        let o = repro(&["run", spec.to_str().unwrap(), "--scale", "smoke", "--out", out.to_str().unwrap(), "-q", "--fresh"]);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        for w in want {
            assert!(err.contains(w), "wanted {w:?} in: {err}");
        }
    };
    let smoke = read(&spec_path("smoke"));
    let with = |v: &str, a: &str, def: &str| smoke.replacen(from, &files(v, a, def), 1);
    refused(
        with("victim", "adversary", "defended-1"),
        &["stage import-defended-flat", "defended_files:", "defended-1.safetensors is a checkpoint after 1 of its 2 iterations"],
    );
    refused(
        with("other-victim", "adversary", "defended"),
        &["stage import-adversary-flat", "adversary_files:", "adversary.safetensors was trained against the victim of hash"],
    );
    // The adversary's fixed lr: the schedule's bounds move with it.
    let lr = "lr: 3e-4,                   // paper Table 1; fixed\n            target_kl: None,\n            lr_factor: 1.2,\n            lr_min: 3e-4,\n            lr_max: 3e-4,\n";
    assert!(smoke.contains(lr), "specs/smoke.ron's adversary lr lines moved");
    let lower =
        "lr: 1e-4,\n            target_kl: None,\n            lr_factor: 1.2,\n            lr_min: 1e-4,\n            lr_max: 1e-4,\n";
    refused(
        with("victim", "adversary", "defended").replacen(lr, lower, 1),
        &[
            "stage import-adversary-flat",
            "other settings than the plan's TrainAdversary stage",
            "the file has `lr: 0.0003,`, the plan `lr: 0.0001,`",
        ],
    );
    // The spec names the file's sha256 before a byte of it changes.
    let text = with("victim", "adversary", "defended");
    let a = assets.join("adversary.safetensors");
    let mut b = std::fs::read(&a).unwrap();
    let k = b.len() - 3;
    b[k] ^= 1;
    std::fs::write(&a, b).unwrap();
    refused(text, &["stage import-adversary-flat", "adversary.safetensors has sha256", "refusing a changed adversary"]);
    let _ = std::fs::remove_dir_all(&d);
}

/// Committed files of every training chain and of the defence's controls
/// (a file entry's `chain` and `control`): a scale that gives flat two chains
/// imports both chains' victims, adversaries, defences and control
/// fine-tunings, trains nothing, and gives every evaluation and every
/// per-chain and pooled claim of the run that trained them, bit for bit. A
/// chain the scale lacks, a chain that shares chain 0's victim, or a
/// control it does not evaluate is refused at the entry's line.
#[test]
fn committed_files_of_every_chain_and_control_give_the_trained_runs_results() {
    let d = tmp("import-chains");
    let at = "max_steps: Some(40), episodes: Some(2), rollout_episodes: Some(1),";
    let seeded = format!("{at} terrains: Some([flat]), seeds: Some([(terrain: flat, chains: 2, victims: 2)]),");
    let spec = common::runs::modified_spec(&d, "fig5", at, &seeded);
    let trained = d.join("trained");
    run_spec(&spec, &trained, 2, &[]);
    // `repro publish` writes every chain's files and the lists that import them.
    let (assets, specs) = (d.join("assets"), d.join("specs"));
    let publish = |extra: &[&str]| {
        let mut args = vec!["publish", trained.to_str().unwrap(), "--assets", assets.to_str().unwrap()];
        args.extend(["--set", "s", "--base", specs.to_str().unwrap()]);
        args.extend(extra);
        repro(&args)
    };
    let o = publish(&[]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let lists = String::from_utf8(o.stdout).unwrap();
    assert_eq!(lists.matches("sha256: ").count(), 10, "2 victims, 2 adversaries, 2 defences, 4 controls:\n{lists}");
    let files = format!("{seeded}\n{lists}");
    let spec_text = read(&spec_path("fig5")).replacen(at, &files, 1);
    std::fs::write(&spec, &spec_text).unwrap();
    let imported = d.join("imported");
    run_spec(&spec, &imported, 2, &[]);
    let manifest = |run: &std::path::Path| -> agmr_repro::stage::Manifest { ron::from_str(&read(&run.join("manifest.ron"))).unwrap() };
    let (t, i) = (manifest(&trained), manifest(&imported));
    let names: Vec<&str> = i.stages.iter().map(|s| s.name.as_str()).collect();
    for n in [
        "import-victim-flat-s1",
        "import-adversary-flat-s1",
        "import-defended-flat-s1",
        "import-control-clean-flat-s1",
        "import-control-random-flat",
    ] {
        assert!(names.contains(&n), "no stage {n} in {names:?}");
    }
    assert!(!names.iter().any(|n| ["train-", "defend-", "control-"].iter().any(|p| n.starts_with(p))), "trained anyway: {names:?}");
    let outputs = |m: &agmr_repro::stage::Manifest, n: &str| m.stages.iter().find(|s| s.name == n).unwrap().outputs.clone();
    let evals: Vec<&str> = t.stages.iter().filter(|s| s.name.starts_with("eval-")).map(|s| s.name.as_str()).collect();
    assert!(evals.iter().any(|n| n.contains("-control-random-") && n.ends_with("-s1")), "{evals:?}");
    for n in &evals {
        assert_eq!(outputs(&i, n), outputs(&t, n), "{n} differs between the trained and the imported run");
    }
    // results.ron: the imported run has no training curves; from its
    // evaluations on, it is the trained run's.
    let results = |run: &std::path::Path| {
        let r = read(&run.join("results.ron"));
        r[r.find("\n    evaluations: [").expect("results.ron has evaluations")..].to_string()
    };
    let (rt, ri) = (results(&trained), results(&imported));
    assert!(rt.contains("chain: 1,") && rt.contains("pooled: 2,"), "no per-chain or pooled claims:\n{rt}");
    assert!(ri == rt, "the evaluations or claims differ between the trained and the imported run");
    // Entries the scale cannot use, each refused at its list's line.
    let line = |text: &str, needle: &str| text[..text.rfind(needle).unwrap()].matches('\n').count() + 1;
    let first = "(terrain: flat, chain: 1, file: \"../assets/victims/s/flat-s1.safetensors\"";
    for (case, from, to, list, says) in [
        (
            "chaintwo",
            first,
            first.replacen("chain: 1", "chain: 2", 1),
            "victim_files",
            "flat chain 2: the scale has 2 chain(s) on flat (seeds)",
        ),
        (
            "sharedvictim",
            "victims: 2)",
            "victims: 1)".into(),
            "victim_files",
            "flat chain 1: the chain attacks chain 0's victim (seeds: victims = 1)",
        ),
        (
            "nocontrol",
            "victims: 2)]),",
            "victims: 2)]), victims: Some([Original, Defended]),".into(),
            "defended_files",
            "flat: control clean: the scale evaluates no Control(Clean) victim",
        ),
    ] {
        let bad = spec_text.replacen(from, &to, 1);
        let (code, err) = bad_spec(case, &bad);
        assert_eq!(code, Some(2), "{err}");
        let l = line(&bad, &format!("{list}: Some(["));
        assert!(err.contains(&format!("{case}.ron:{l}:")) && err.contains(&format!("{list}: {says}")), "{err}");
    }
    // Publishing again keeps the files; other bytes at a destination are
    // kept unless --force; a stage output that is not the recorded one, or
    // a folder that is no finished run, is refused.
    let o = publish(&[]);
    assert!(o.status.success() && text(&o).matches("kept, the same bytes").count() == 10, "{}", text(&o));
    let mine = d.join("assets/victims/s/flat.safetensors");
    let want = std::fs::read(&mine).unwrap();
    std::fs::write(&mine, b"the user's").unwrap();
    let o = publish(&[]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("flat.safetensors exists with other contents"), "{}", text(&o));
    assert_eq!(std::fs::read(&mine).unwrap(), b"the user's");
    assert!(publish(&["--force"]).status.success());
    assert_eq!(std::fs::read(&mine).unwrap(), want);
    let mask = trained.join("stages/train-adversary-flat-s1/adversary.safetensors");
    let mut bytes = std::fs::read(&mask).unwrap();
    bytes.push(0);
    std::fs::write(&mask, bytes).unwrap();
    let o = publish(&[]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("stage train-adversary-flat-s1: ") && text(&o).contains("is not what the run recorded"), "{}", text(&o));
    let o = repro(&["publish", d.to_str().unwrap(), "--set", "s"]);
    assert!(o.status.code() == Some(2) && text(&o).contains("not a run folder"), "{}", text(&o));
    remove([d]);
}

/// The specs whose `paper-committed` scale runs the paper scale's
/// evaluations from its committed artifacts; each has goldens blessed from
/// the run docs/results.md reports.
const COMMITTED: [&str; 5] = ["table2", "fig1", "fig4", "fig5", "fig6"];

/// `paper-committed` reruns the paper scale's evaluations from the committed
/// converged victims, finished adversaries and defences (assets/*/paper/),
/// each imported by sha256: a fresh run trains nothing and passes `--check`
/// against its goldens, so a reviewer gets the paper-scale numbers in
/// minutes, bit for bit.
#[test]
fn the_committed_paper_scale_reruns_to_its_goldens() {
    let with: Vec<&str> =
        SPECS.into_iter().filter(|n| spec::load(&spec_path(n)).unwrap().spec().scales.contains_key("paper-committed")).collect();
    assert_eq!(with, COMMITTED, "the specs with a paper-committed scale");
    // Each run may take the stages the runs before it computed (table2's
    // evaluations are also fig5's and fig6's, under the same keys), so
    // every stage is computed once here and every spec is still checked
    // whole against its goldens. Two evaluations at once, one thread each:
    // table2's took 61 s so against 92 s one at a time on two threads
    // (2026-12-25, a 2-vCPU machine), and this test reruns every
    // evaluation of the paper scale.
    let mut earlier: Vec<std::path::PathBuf> = Vec::new();
    for name in COMMITTED {
        let (spec, out) = (spec_path(name), tmp(&format!("committed-{name}")));
        let (s, d) = (spec.to_str().unwrap(), out.to_str().unwrap());
        let mut args = vec!["run", s, "--scale", "paper-committed", "--out", d, "--jobs", "2", "-q", "--check"];
        for e in &earlier {
            args.extend(["--reuse", e.to_str().unwrap()]);
        }
        let o = repro(&args);
        assert!(o.status.success(), "{name}: --check failed:\n{}", common::runs::text(&o));
        let m: agmr_repro::stage::Manifest = ron::from_str(&read(&out.join("manifest.ron"))).unwrap();
        let trained: Vec<&str> = m
            .stages
            .iter()
            .map(|s| s.name.as_str())
            .filter(|n| !["import-", "eval-", "render-"].iter().any(|p| n.starts_with(p)))
            .collect();
        assert!(trained.is_empty(), "{name}: the committed scale computed {trained:?}");
        earlier.push(out);
    }
    for out in earlier {
        let _ = std::fs::remove_dir_all(&out);
    }
}

/// A committed paper-scale run folder that has not finished (no
/// manifest.ron) is a training spread over days and machines, resumed from
/// its committed checkpoints: a change that moved the keys of its stages
/// would restart it from nothing without a word. So every stage found
/// there, stored or begun, must still stand under the current code and
/// spec: stored with its key, or resumable from its newest checkpoint. (A
/// finished run is a record, audited by `repro audit`; a later
/// CODE_VERSION may leave it.)
#[test]
fn the_committed_unfinished_runs_resume_under_this_code() {
    for (run, committed) in paper_runs() {
        if run.join("manifest.ron").exists() {
            continue;
        }
        let plan = spec::load(&spec_path(committed.spec())).unwrap().resolve(committed.scale()).unwrap();
        let rows = agmr_repro::stage::standing(&plan, &run, &[]);
        let folders = stage_folders(&run);
        assert!(!folders.is_empty(), "{}: an unfinished run with no stage begun", run.display());
        for (name, dir) in folders {
            let Some((_, at)) = rows.iter().find(|(def, _)| def.name == name) else {
                panic!("{}: {name} is no stage of {} at scale {}", dir.display(), committed.spec(), committed.scale());
            };
            assert!(
                !matches!(at, agmr_repro::stage::Standing::ToRun),
                "{}: no longer stands under this code: its key moved (CODE_VERSION, the spec or a stage's config), \
                 so `repro run` would compute it again from nothing",
                dir.display()
            );
        }
    }
}

/// The committed run folders of the paper scale under runs/, each with the
/// plan it recorded. (A smaller scale's folder is minutes or hours of work
/// left by a local run, nothing resumed across machines.)
fn paper_runs() -> Vec<(std::path::PathBuf, spec::Plan)> {
    let mut runs = Vec::new();
    for e in std::fs::read_dir(root().join("runs")).unwrap().flatten() {
        let run = e.path();
        if run.join("plan.ron").is_file() {
            let plan: spec::Plan = ron::from_str(&read(&run.join("plan.ron"))).unwrap();
            if plan.scale() == "paper" {
                runs.push((run, plan));
            }
        }
    }
    runs
}

/// The stage folders of `run`, each with the name of its stage: a stored
/// stage's `<stage>`, and a stopped training's `<stage>.tmp-<pid>`.
fn stage_folders(run: &std::path::Path) -> Vec<(String, std::path::PathBuf)> {
    let dirs = std::fs::read_dir(run.join("stages")).unwrap().flatten();
    dirs.map(|d| (d.file_name().to_string_lossy().split(".tmp-").next().unwrap().to_string(), d.path())).collect()
}

/// The paper-scale run's seed-0 trainings are the trainings of the
/// committed paper artifacts (`assets/{victims,adversaries}/training/paper/`),
/// which it replaces: every row that both logs hold is the same in every
/// column both have but the wall clock. A change that moved a resumed
/// training's bits without a CODE_VERSION bump fails here once its rows
/// are committed, not days later at the artifact's sha256. When those
/// committed logs are retired, so is this test.
#[test]
fn the_paper_runs_seed_zero_trainings_log_the_committed_trainings() {
    let rows = |log: &std::path::Path| -> Vec<std::collections::BTreeMap<String, String>> {
        let text = read(log);
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        lines.map(|l| header.iter().map(|h| h.to_string()).zip(l.split(',').map(String::from)).collect()).collect()
    };
    let mut compared = 0;
    // The specs whose paper-scale trainings are table2's (the physics study's train on other physics).
    for (run, _) in paper_runs().into_iter().filter(|(_, p)| ["table2", "fig5", "fig6", "sensitivity"].contains(&p.spec())) {
        for (stage, dir) in stage_folders(&run) {
            let Some((kind, terrain)) = stage.strip_prefix("train-").and_then(|s| s.split_once('-')) else { continue };
            let committed = root().join(format!("assets/{kind}s/training/paper/{terrain}/log.csv"));
            if !["victim", "adversary"].contains(&kind) || !committed.exists() || !dir.join("log.csv").exists() {
                continue; // a later seed (`-s1`), or no committed training
            }
            let (mine, theirs) = (rows(&dir.join("log.csv")), rows(&committed));
            assert!(!mine.is_empty() && mine.len() <= theirs.len(), "{}: {} rows", dir.display(), mine.len());
            for (i, (m, t)) in mine.iter().zip(&theirs).enumerate() {
                for (col, v) in m.iter().filter(|(c, _)| c.as_str() != "samples_per_s") {
                    if let Some(w) = t.get(col) {
                        assert_eq!(v, w, "{}: row {} column {col}: not the committed training's", dir.display(), i + 1);
                    }
                }
            }
            compared += 1;
        }
    }
    assert!(compared > 0, "no seed-0 paper training under runs/ has a committed training log to compare");
}

/// The committed victims were trained with the specs' victim settings (the
/// paper scale: 100 envs x 400 steps), so a spec that imports them runs its
/// defence and evaluations with the settings the victims learnt under.
#[test]
fn committed_victims_were_trained_with_the_specs_settings() {
    let plan = spec::load(&spec_path("table2")).unwrap().resolve("paper").unwrap();
    for t in ["flat", "hill", "obstacle"] {
        let (_, cfg) = agmr_repro::rl::ppo::Agent::load(&root().join(format!("assets/victims/{t}.safetensors"))).unwrap();
        assert_eq!(cfg, plan.victim.ppo, "assets/victims/{t}.safetensors was trained with other PPO settings than specs/table2.ron");
    }
    assert_eq!(plan.victim.env, agmr_repro::env::EnvConfig::default(), "the committed victims were trained with EnvConfig::default()");
}

/// `repro train-adversary --terrain T` and `repro defend --terrain T` (their
/// defaults, seed 0) train with exactly the settings of the paper scale's
/// adversary and defence stages of every spec that runs them, so the long
/// trainings run with the CLI are those stages.
#[test]
fn the_cli_adversary_and_defence_are_the_paper_scales_stages() {
    use agmr_repro::terrain::TerrainKind;
    use agmr_repro::train::adversary::AdversaryConfig;
    let mut checked_defence = false;
    for name in ["table2", "table2x", "fig5", "fig6"] {
        let plan = spec::load(&spec_path(name)).unwrap().resolve("paper").unwrap();
        for t in TerrainKind::ALL {
            let stage = plan.adversary.config(plan.seed, t, &plan.victim.env, &plan.attack);
            let cli = AdversaryConfig { seed: 0, terrain: t, ..AdversaryConfig::default() };
            assert_eq!(stage, cli, "{name} {t:?}: the paper-scale adversary stage differs from `repro train-adversary`");
            if plan.has(spec::StageKind::Defend) {
                let stage = plan.defense.config(plan.seed, t, &plan.victim.env, &plan.attack);
                let cli = agmr_repro::train::defense::DefenseConfig { seed: 0, terrain: t, ..Default::default() };
                assert_eq!(stage, cli, "{name} {t:?}: the paper-scale defence stage differs from `repro defend`");
                checked_defence = true;
            }
        }
    }
    assert!(checked_defence, "no spec of the list has a Defend stage");
}

/// `repro train-sarl`, `repro train-paad` and `repro train-sarsa` with their
/// defaults train what the paper scale's SA-RL, PA-AD and robust Sarsa
/// stages train (table2x), so a committed training of any is that stage's.
#[test]
fn the_cli_learned_attacks_are_the_paper_scales_stages() {
    use agmr_repro::terrain::TerrainKind;
    use agmr_repro::train::sarl::{Actor, SarlConfig};
    use agmr_repro::train::sarsa::SarsaConfig;
    let plan = spec::load(&spec_path("table2x")).unwrap().resolve("paper").unwrap();
    for t in TerrainKind::ALL {
        let stage = plan.sarl.as_ref().unwrap().config(plan.seed, t, &plan.victim.env, &plan.attack, false);
        let cli = SarlConfig { terrain: t, ..SarlConfig::default() };
        assert_eq!(stage, cli, "{t:?}: the paper-scale SA-RL stage differs from `repro train-sarl`");
        let stage = plan.paad.as_ref().unwrap().config(plan.seed, t, &plan.victim.env, &plan.attack, true);
        let cli = SarlConfig { terrain: t, actor: Some(Actor::default()), ..SarlConfig::default() };
        assert_eq!(stage, cli, "{t:?}: the paper-scale PA-AD stage differs from `repro train-paad`");
        let graph = agmr_repro::stage::graph(&plan);
        let def = graph.iter().find(|d| d.name == agmr_repro::stage::learned_stage(agmr_repro::attack::Method::Sarsa, t)).unwrap();
        let agmr_repro::stage::StageConfig::TrainSarsa { sarsa: stage } = &def.config else {
            panic!("{} is not a TrainSarsa stage", def.name)
        };
        let stage = stage.clone();
        let cli = SarsaConfig { terrain: t, ..SarsaConfig::default() };
        assert_eq!(stage, cli, "{t:?}: the paper-scale robust Sarsa stage differs from `repro train-sarsa`");
    }
}

/// Each committed converged victim (assets/victims/paper/) is its
/// training's committed checkpoint exported (so the paper scale's victim
/// stage writes its weights and metadata), and walks 50 fresh evaluation
/// episodes without a fall at 3 m/s or more. The committed victims predate
/// the JSON twin, which the export now adds: the tensors and the RON must
/// be equal, and the JSON is the export's alone.
#[test]
fn the_converged_victims_are_their_trainings_checkpoints_and_do_not_fall() {
    let dir = root().join("assets/victims/paper");
    let mut checked = 0;
    for t in ["flat", "hill", "obstacle"] {
        let victim = dir.join(format!("{t}.safetensors"));
        if !victim.exists() {
            continue;
        }
        let training = root().join(format!("assets/victims/training/paper/{t}"));
        let ckpt = training.join(read(&training.join("latest")).trim());
        let out = tmp(&format!("converged-{t}"));
        std::fs::create_dir_all(&out).unwrap();
        let exported = out.join("policy.safetensors");
        common::run(&common::repro(), &["export", "--checkpoint", ckpt.to_str().unwrap(), "--out", exported.to_str().unwrap()], false);
        let (e, v) = (io::load(&exported).unwrap(), io::load(&victim).unwrap());
        assert!(e.tensors == v.tensors && e.meta == v.meta, "{t}: the victim is not the export of {}", ckpt.display());
        assert!(e.meta_json.is_some() && v.meta_json.is_none(), "{t}: the JSON twin is the new export's alone");
        let eval =
            common::run(&common::repro(), &["eval", "--victim", victim.to_str().unwrap(), "--terrain", t, "--episodes", "50"], false);
        assert!(eval.contains("falls: 0,"), "{t}: the converged victim falls:\n{eval}");
        let v: f64 = eval.split("velocity_mean: ").nth(1).and_then(|r| r.split(',').next()).and_then(|x| x.parse().ok()).unwrap();
        assert!(v >= 3.0, "{t}: the converged victim walks at {v} m/s, under the 3 m/s a converged victim must reach");
        checked += 1;
        let _ = std::fs::remove_dir_all(&out);
    }
    assert_eq!(checked, 3, "not every terrain has its converged victim in {}", dir.display());
}

/// `repro run --reuse OTHER_RUN` takes verified stages with matching keys
/// from another run folder instead of recomputing them, and passes over a
/// stage there that fails verification: the manifest equals a run from
/// scratch either way.
#[test]
fn reuse_takes_verified_stages_from_another_run() {
    let a = tmp("reuse-a");
    run_spec(&spec_path("smoke"), &a, 2, &[]);
    let want = read(&a.join("manifest.ron"));
    // Corrupt one evaluation in A: B must recompute it, not copy it.
    let bad = a.join("stages/eval-flat-original-fgsm-0.125/summary.ron");
    std::fs::write(&bad, read(&bad).replacen("episodes", "episodez", 1)).unwrap();
    let b = tmp("reuse-b");
    let o = run_spec(&spec_path("smoke"), &b, 2, &["--reuse", a.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("stages: 11, reused: 10"), "{stdout}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("warning: stage eval-flat-original-fgsm-0.125: summary.ron in") && err.contains("not reused"), "{err}");
    assert_eq!(read(&b.join("manifest.ron")), want, "a run with reused stages differs from one from scratch");
    let t = read(&b.join("timings.ron"));
    assert!(t.contains("(\"eval-flat-original-fgsm-0.125\"") && t.matches("\"computed\"").count() == 1, "{t}");
    for d in [a, b] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_run_without_a_terminal_prints_progress_lines_and_quiet_silences_them() {
    let out = tmp("progress");
    // stderr is a pipe here, as in a log file, CI or a batch job.
    let o = repro(&["run", spec_path("smoke").to_str().unwrap(), "--scale", "smoke", "--out", out.to_str().unwrap(), "--threads", "1"]);
    assert!(o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    for it in ["iteration 1/2", "iteration 2/2"] {
        let line = err.lines().find(|l| l.contains(it)).unwrap_or_else(|| panic!("no progress line {it:?} in:\n{err}"));
        assert!(line.contains("samples/s") && line.contains("elapsed") && line.contains("left ~"), "{line}");
    }
    let quiet = tmp("progress-quiet");
    let o = run_spec(&spec_path("smoke"), &quiet, 1, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("iteration 1/2") && !err.contains("[1/"), "--quiet printed:\n{err}");
    remove([out, quiet]);
}

#[test]
fn a_run_estimated_past_an_hour_says_so_at_its_start_with_the_scale_that_fits() {
    use std::io::{BufRead, BufReader};
    let out = tmp("long");
    // table2 at its default (paper) scale: read its first lines, then stop it.
    let mut child = Command::new(env!("CARGO_BIN_EXE_repro"))
        .args(["run", spec_path("table2").to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "1"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = Vec::new();
    for line in BufReader::new(child.stderr.take().unwrap()).lines() {
        let line = line.unwrap();
        let first_stage = line.starts_with("[1/");
        lines.push(line);
        if first_stage {
            break;
        }
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let text = lines.join("\n");
    assert!(text.contains("warning: the paper scale is estimated at") && (text.contains(" h ") || text.contains("days")), "{text}");
    assert!(text.contains("`--scale reduced` takes about") && text.contains("min"), "{text}");
    // A smoke run says nothing of the kind.
    let short = tmp("short");
    let o = repro(&["run", spec_path("smoke").to_str().unwrap(), "--scale", "smoke", "--out", short.to_str().unwrap()]);
    assert!(!String::from_utf8_lossy(&o.stderr).contains("warning: the"));
    remove([out, short]);
}

#[test]
fn plan_lists_each_stage_with_its_standing_and_estimate_and_writes_nothing() {
    let out = tmp("plan").join("run");
    let smoke = spec_path("smoke");
    let plan = |extra: &[&str]| {
        let mut args = vec!["run", smoke.to_str().unwrap(), "--scale", "smoke", "--out", out.to_str().unwrap(), "--plan"];
        args.extend_from_slice(extra);
        let o = repro(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).to_string()
    };
    let before = plan(&[]);
    assert!(!out.exists(), "--plan created the run folder");
    let stages = spec::load(&spec_path("smoke")).unwrap().resolve("smoke").map(|p| agmr_repro::stage::graph(&p)).unwrap();
    for d in &stages {
        let line = before
            .lines()
            .find(|l| l.split_whitespace().next() == Some(&d.name))
            .unwrap_or_else(|| panic!("{} not listed:\n{before}", d.name));
        assert!(line.contains("to run"), "{line}");
    }
    assert!(before.contains(&format!("{} stages, 0 stored", stages.len())), "{before}");
    run_spec(&spec_path("smoke"), &out, 2, &[]);
    let after = plan(&[]);
    assert!(after.contains(&format!("{} stages, {} stored; to run: about 0 s", stages.len(), stages.len())), "{after}");
    // Another folder sees the stored stages through --reuse.
    let other = tmp("plan-other").join("run");
    let plan_reusing = || {
        let args = ["run", smoke.to_str().unwrap(), "--scale", "smoke", "--out", other.to_str().unwrap(), "--plan"];
        repro(&[&args[..], &["--reuse", out.to_str().unwrap()]].concat())
    };
    let o = plan_reusing();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.lines().skip(2).take(stages.len()).all(|l| l.contains(&format!("in {}", out.display()))), "{text}");
    assert!(!String::from_utf8_lossy(&o.stderr).contains("has not finished"), "{}", String::from_utf8_lossy(&o.stderr));
    // An unfinished run's stages are vouched for only by the stages that
    // read them: the last ones are not reused, and --plan says why.
    std::fs::remove_file(out.join("manifest.ron")).unwrap();
    let o = plan_reusing();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&format!("note: --reuse {}: its run has not finished (no manifest.ron)", out.display())), "{err}");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.lines().any(|l| l.starts_with("train-victim-flat ") && l.contains(&format!("in {}", out.display()))), "{text}");
    assert!(text.lines().any(|l| l.starts_with("render-") && l.contains("to run")), "{text}");
    remove([out.parent().unwrap(), other.parent().unwrap()]);
}

/// `--bless` writes the golden timings of the run that computed the stages;
/// blessing the same run again, every stage stored, keeps them instead of
/// writing the near-zero times of stored stages.
#[test]
fn blessing_a_stored_run_keeps_the_timings_of_the_run_that_computed_it() {
    let project = tmp("bless");
    std::fs::create_dir_all(project.join("specs")).unwrap();
    std::fs::create_dir_all(project.join("golden")).unwrap();
    let spec = project.join("specs/smoke.ron");
    std::fs::copy(spec_path("smoke"), &spec).unwrap();
    let out = project.join("run");
    let timings = project.join("golden/smoke.smoke.timings.ron");
    run_spec(&spec, &out, 1, &["--bless"]);
    let computed = read(&timings);
    assert!(computed.contains("\"computed\""), "{computed}");
    let o = run_spec(&spec, &out, 1, &["--bless"]);
    assert_eq!(read(&timings), computed, "a stored run's bless replaced the timings");
    assert!(String::from_utf8_lossy(&o.stderr).contains("keeps the timings"));
    assert!(project.join("golden/smoke.smoke.manifest.snap").exists());
    // A new title recomputes the renders alone: every other stage keeps
    // the entry of the bless that computed it.
    let text = read(&spec).replacen("title: \"", "title: \"retitled: ", 1);
    std::fs::write(&spec, text).unwrap();
    run_spec(&spec, &out, 1, &["--bless"]);
    let merged = read(&timings);
    let entries = |t: &str| t.lines().filter(|l| l.trim_start().starts_with("(\"")).map(str::to_string).collect::<Vec<_>>();
    let (before, after) = (entries(&computed), entries(&merged));
    assert_eq!(before.len(), after.len(), "{merged}");
    for (b, a) in before.iter().zip(&after) {
        assert!(a.ends_with("\"computed\"),"), "{a}");
        assert_eq!(a == b, !a.contains("\"render-"), "only the renders were timed again: {a}");
    }
    remove([project]);
}

/// The paper scale trains what the committed paper-scale trainings trained:
/// its victim and AGMR adversary stages (table2) and its defence stages
/// (fig5), run for one iteration exactly as `repro run --scale paper` runs
/// them, write the first row of each committed training's log bit for bit
/// (every column but the wall-clock and torque diagnostics). An adversary
/// stage reads the committed converged victim, which is what its victim
/// stage writes (`the_converged_victims_are_their_trainings_checkpoints_and_do_not_fall`),
/// and a defence stage also the committed finished adversary.
#[test]
fn the_paper_scales_training_stages_start_as_the_committed_trainings() {
    use agmr_repro::rl::train::is_diagnostic;
    use agmr_repro::stage::{exec, graph, stage_dir, StageConfig};
    let table2 = spec::load(&spec_path("table2")).unwrap().resolve("paper").unwrap();
    let fig5 = spec::load(&spec_path("fig5")).unwrap().resolve("paper").unwrap();
    let run = tmp("paper-first");
    let ctx = exec::Ctx { run: &run, base: &root().join("specs"), threads: 2, resume: false, progress: false, label: None };
    // Every column of the first row but the diagnostic ones, by header name.
    let first_row = |log: &std::path::Path| -> Vec<(String, String)> {
        let text = read(log);
        let mut lines = text.lines();
        let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
        let row = lines.next().unwrap_or_else(|| panic!("{}: no rows", log.display()));
        header.into_iter().zip(row.split(',').map(String::from)).filter(|(h, _)| !is_diagnostic(h)).collect()
    };
    // A committed file (with its sidecar) as the output `name` of stage `stage`.
    let provide = |stage: &str, file: &str, name: &str| {
        let dir = stage_dir(&run, stage);
        std::fs::create_dir_all(&dir).unwrap();
        for ext in ["", ".sha256"] {
            std::fs::copy(root().join(format!("{file}{ext}")), dir.join(format!("{name}{ext}"))).unwrap();
        }
    };
    let mut checked = 0;
    for t in ["flat", "hill", "obstacle"] {
        for (plan, stage, committed) in [
            (&table2, format!("train-victim-{t}"), format!("assets/victims/training/paper/{t}/log.csv")),
            (&table2, format!("train-adversary-{t}"), format!("assets/adversaries/training/paper/{t}/log.csv")),
            (&fig5, format!("defend-{t}"), format!("assets/defences/training/paper/{t}/log.csv")),
        ] {
            let committed = root().join(committed);
            if !committed.exists() {
                continue;
            }
            let mut def = graph(plan).into_iter().find(|d| d.name == stage).unwrap_or_else(|| panic!("no stage {stage}"));
            let victim = format!("assets/victims/paper/{t}.safetensors");
            match &mut def.config {
                StageConfig::TrainVictim { train } => train.iterations = 1,
                StageConfig::TrainAdversary { adversary, .. } => {
                    adversary.iterations = 1;
                    provide(def.victim().unwrap(), &victim, "policy.safetensors");
                }
                StageConfig::Defend { defense, .. } => {
                    defense.iterations = 1;
                    provide(def.victim().unwrap(), &victim, "policy.safetensors");
                    provide(def.attacker().unwrap(), &format!("assets/adversaries/paper/{t}.safetensors"), "adversary.safetensors");
                }
                c => panic!("{stage}: {c:?}"),
            }
            let dir = stage_dir(&run, &format!("{stage}-one"));
            std::fs::create_dir_all(&dir).unwrap();
            exec::compute(&def, &ctx, &dir).unwrap();
            assert_eq!(
                first_row(&dir.join("log.csv")),
                first_row(&committed),
                "{stage}: the paper scale's first iteration is not the committed one's"
            );
            checked += 1;
        }
    }
    // The three victims and at least the three adversaries are committed.
    assert!(checked >= 6, "only {checked} committed trainings compared");
    let _ = std::fs::remove_dir_all(&run);
}

/// `repro eval` reproduces the evaluation stages of a spec: on the committed
/// victims, with 50 episodes as table2's reduced scale runs them, it prints
/// the golden's R, V and F, their spreads and their 95% intervals, every
/// value equal (clean on hill, PGD on flat, the critic attack on obstacle);
/// and beside F the exact interval the tables give, not the bootstrap's,
/// which puts no fall at [0, 0].
#[test]
fn repro_eval_gives_the_reduced_goldens_evaluations() {
    use agmr_repro::artifacts::Results;
    /// What `repro eval` prints, the fields compared.
    #[derive(serde::Deserialize)]
    struct Printed {
        reward_mean: f64,
        reward_std: f64,
        velocity_mean: f64,
        velocity_std: f64,
        falls: usize,
        falls_exact: (f64, f64),
        intervals: agmr_repro::eval::Intervals,
    }
    let golden = read(&root().join("golden/table2x.reduced.results.snap"));
    // The insta header ends at the second `---` line.
    let body = golden.splitn(3, "---\n").nth(2).unwrap();
    let results: Results = ron::from_str(body).unwrap();
    let mut no_fall = 0;
    for (terrain, attack) in [("hill", "none"), ("flat", "pgd"), ("obstacle", "critic")] {
        let row = results
            .evaluations
            .iter()
            .find(|r| r.terrain.name() == terrain && r.attack == attack)
            .unwrap_or_else(|| panic!("no golden row {terrain} {attack}"));
        let victim = root().join(format!("assets/victims/{terrain}.safetensors"));
        let args = ["eval", "--victim", victim.to_str().unwrap(), "--terrain", terrain, "--episodes", "50", "--attack", attack];
        let o = repro(&[&args[..], &["--threads", "2"]].concat());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let got: Printed = ron::from_str(&String::from_utf8(o.stdout).unwrap()).unwrap();
        let printed = ((got.reward_mean, got.reward_std), (got.velocity_mean, got.velocity_std), got.falls, got.intervals);
        let want = (row.r, row.v, row.f, row.ci);
        assert_eq!(printed, want, "{terrain} {attack}: repro eval differs from the reduced golden's stage");
        let exact = agmr_repro::report::falls_exact(row.f, 50).unwrap();
        assert_eq!(got.falls_exact, exact, "{terrain} {attack}: the printed interval of F is not the exact one");
        if got.falls == 0 {
            // 1 - 0.025^(1/50) of 50 episodes: the exact upper end of no fall.
            assert!((got.falls_exact.1 - 3.556).abs() < 1e-3, "{terrain} {attack}: {:?}", got.falls_exact);
            no_fall += 1;
        }
    }
    assert!(no_fall > 0, "no evaluation without a fall: the exact upper end of 0 falls is not checked");
}
