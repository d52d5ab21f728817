//! The simulator's must-shows: standing, falling, collapsing, and the same
//! bits for any thread count, debug and release, and another CPU (qemu).

mod common;

use agmr_repro::env::{EnvBuilder, EnvError, VecEnvBuilder, ACT_DIM};
use agmr_repro::hash::Hasher;
use agmr_repro::seed::SeedKey;
use agmr_repro::terrain::TerrainKind;
use rand::Rng;

/// Runs `envs` envs for `steps` control steps; returns (hash, falls, min and max base height).
fn rollout(
    kind: TerrainKind,
    seed: u64,
    envs: usize,
    steps: usize,
    threads: usize,
    random: bool,
    passive: bool,
) -> (String, u64, f32, f32) {
    let root = SeedKey::root(seed);
    let builder = EnvBuilder::new(kind, &root.child("terrain"));
    let mut v = VecEnvBuilder::new(builder, envs, root.child("sim")).threads(threads).build().unwrap();
    if passive {
        for e in v.envs_mut() {
            e.set_pd(0.0, 0.0);
        }
    }
    let mut rng = root.stream("policy");
    let mut h = Hasher::new();
    h.f32s(&v.reset_all().unwrap());
    let mut a = vec![0.0f32; envs * ACT_DIM];
    let (mut falls, mut lo, mut hi) = (0, f32::INFINITY, f32::NEG_INFINITY);
    for _ in 0..steps {
        if random {
            a.iter_mut().for_each(|x| *x = 2.0 * rng.gen::<f32>() - 1.0);
        }
        let b = v.step(&a).unwrap();
        h.f32s(&b.obs).f32s(&b.reward);
        for i in 0..envs {
            h.bool(b.done[i]);
            falls += b.fell[i] as u64;
            lo = lo.min(b.info[i].base_height);
            hi = hi.max(b.info[i].base_height);
        }
    }
    (h.finish(), falls, lo, hi)
}

#[test]
fn stands_on_flat_for_a_whole_episode() {
    let (_, falls, lo, hi) = rollout(TerrainKind::Flat, 1, 4, 400, 2, false, false);
    assert_eq!(falls, 0);
    assert!(lo >= 0.40 && hi <= 0.55, "base height {lo}..{hi}");
}

#[test]
fn stands_on_hill_and_obstacle() {
    for kind in [TerrainKind::Hill, TerrainKind::Obstacle] {
        let (_, falls, lo, _) = rollout(kind, 2, 2, 400, 2, false, false);
        assert_eq!(falls, 0, "{kind}");
        assert!(lo >= 0.35, "{kind}: {lo}");
    }
}

#[test]
fn random_full_scale_actions_make_some_episodes_fall() {
    let (_, falls, _, _) = rollout(TerrainKind::Flat, 0, 10, 400, 2, true, false);
    assert!(falls > 0, "no fall detected under random actions");
}

#[test]
fn a_passive_robot_collapses_and_is_reported_fallen() {
    let (_, falls, lo, _) = rollout(TerrainKind::Flat, 0, 1, 100, 1, false, true);
    assert!(falls >= 1);
    assert!(lo < 0.3, "{lo}");
}

#[test]
fn same_bits_for_one_and_two_threads() {
    for kind in TerrainKind::ALL {
        let a = rollout(kind, 3, 5, 150, 1, true, false);
        let b = rollout(kind, 3, 5, 150, 2, true, false);
        assert_eq!(a.0, b.0, "{kind}");
    }
}

#[test]
fn seeds_change_the_trajectory() {
    assert_ne!(rollout(TerrainKind::Hill, 4, 1, 20, 1, false, false).0, rollout(TerrainKind::Hill, 5, 1, 20, 1, false, false).0);
}

fn sim_hash(bin: &std::path::Path, terrain: &str, threads: &str, under_qemu: bool) -> String {
    let out = common::run(
        bin,
        &["sim", "--terrain", terrain, "--seed", "9", "--steps", "60", "--envs", "2", "--policy", "random", "--threads", threads],
        under_qemu,
    );
    out.lines().find_map(|l| l.trim().strip_prefix("hash: ")).expect("hash line").to_string()
}

#[test]
fn cli_hash_same_natively_and_on_nehalem_under_qemu() {
    for terrain in ["flat", "hill", "obstacle"] {
        let native = sim_hash(&common::repro(), terrain, "2", false);
        let other = sim_hash(&common::repro(), terrain, "1", true);
        assert_eq!(native, other, "{terrain}: native vs qemu -cpu {}", common::OTHER_CPU);
    }
}

#[test]
fn cli_hash_same_in_debug_and_release() {
    let other = common::repro_other_profile();
    for terrain in ["flat", "obstacle"] {
        assert_eq!(sim_hash(&common::repro(), terrain, "1", false), sim_hash(&other, terrain, "2", false), "{terrain}");
    }
}

fn repro_err(args: &[&str]) -> String {
    let out = std::process::Command::new(common::repro()).args(args).output().unwrap();
    assert!(!out.status.success(), "{args:?} should fail");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    err
}

#[test]
fn bad_input_is_a_clear_error() {
    assert!(repro_err(&["sim", "--terrain", "moon"]).contains("moon"));
    assert!(repro_err(&["sim", "--terrain", "flat", "--steps", "-5"]).contains("-5"));
    assert!(repro_err(&["sim", "--terrain", "flat", "--steps", "0"]).contains("--steps"));
    let dir = std::env::temp_dir().join(format!("agmr-sim-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.ron");
    let good = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/anymal.ron")).unwrap();
    std::fs::write(&bad, good.replace("kp: 50.0", "kp: \"fifty\"")).unwrap();
    let e = repro_err(&["sim", "--terrain", "flat", "--asset", bad.to_str().unwrap()]);
    assert!(e.contains("bad.ron:") && e.contains("Expected float"), "{e}");
    let line = good.lines().position(|l| l.contains("kp: 50.0")).unwrap() + 1;
    assert!(e.contains(&format!("bad.ron:{line}:")), "{e}");
    std::fs::write(&bad, good.replace("foot_radius: 0.035", "foot_radius: 0.0")).unwrap();
    let e = repro_err(&["sim", "--terrain", "flat", "--asset", bad.to_str().unwrap()]);
    assert!(e.contains("foot_radius") && e.contains("positive"), "{e}");
    let e = repro_err(&["sim", "--terrain", "flat", "--asset", dir.join("missing.ron").to_str().unwrap()]);
    assert!(e.contains("missing.ron"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn non_finite_actions_are_errors_that_name_the_env() {
    let root = SeedKey::root(0);
    let mut v = VecEnvBuilder::new(EnvBuilder::new(TerrainKind::Flat, &root), 2, root.child("sim")).build().unwrap();
    v.reset_all().unwrap();
    let mut a = vec![0.0f32; 2 * ACT_DIM];
    a[ACT_DIM + 3] = f32::NAN;
    let e = v.step(&a).unwrap_err();
    let in_env_1 = matches!(&e, EnvError::InEnv { env: 1, source, .. } if matches!(**source, EnvError::ActionNonFinite(3)));
    assert!(in_env_1, "{e:?}");
    assert!(v.step(&a[..5]).is_err());
}
