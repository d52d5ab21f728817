//! Terrains and the fall rule as a reviewer checks them: no base below the
//! surface goes uncounted, terrains cover every reachable position, and each
//! evaluation episode runs on its own terrain instance.

mod common;

use agmr_repro::env::{EnvBuilder, EnvConfig};
use agmr_repro::eval::{episode_seed, evaluate, Attacked, StepRecord};
use agmr_repro::rl::ppo::Agent;
use agmr_repro::seed::SeedKey;
use agmr_repro::terrain::{Terrain, TerrainKind, TerrainParams};
use std::path::{Path, PathBuf};

fn asset(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// `repro eval --terrain T --seed S` with per-step records, as the library runs it.
fn eval_records(victim: &str, kind: TerrainKind, episodes: usize, seed: u64) -> (agmr_repro::eval::EvalSummary, Vec<StepRecord>) {
    let (agent, _) = Agent::load(&asset(victim)).unwrap();
    let root = SeedKey::root(seed);
    let builder = EnvBuilder::new(kind, &root.child("terrain"));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let mut ctrl = Attacked::new(&agent, None, false);
    let mut rec = Vec::new();
    let s =
        evaluate(&builder, episodes, agmr_repro::eval::stats::RESAMPLES, &root.child("eval"), &pool, &mut ctrl, Some(&mut rec)).unwrap();
    (s, rec)
}

/// The instance evaluation episode `k` of `--seed seed` runs on.
fn instance(kind: TerrainKind, seed: u64, k: usize) -> Terrain {
    let key = SeedKey::root(episode_seed(&SeedKey::root(seed).child("eval"), k)).child("terrain");
    Terrain::build(kind, &TerrainParams::default_params(), &key, 0.8)
}

#[test]
fn the_old_hill_victim_never_goes_below_the_surface_uncounted() {
    // Before the fix, this victim's base was below the hill's lowest point in
    // all 10 of these episodes, each counted as walking.
    let (s, rec) = eval_records("assets/victims/superseded/hill-2026-12-13.safetensors", TerrainKind::Hill, 10, 0);
    let clearance = EnvConfig::default().base_clearance;
    let terrains: Vec<Terrain> = (0..10).map(|k| instance(TerrainKind::Hill, 0, k)).collect();
    for r in &rec {
        let ep = &s.per_episode[r.episode];
        let last_of_a_fall = ep.fell && r.step == ep.steps;
        let terrain = &terrains[r.episode];
        let ground = terrain.surface(r.base_x, r.base_y);
        let above = ground.is_some_and(|g| r.base_height >= g + clearance);
        assert!(
            above || last_of_a_fall,
            "episode {} step {}: base at ({}, {}, {}) over ground {ground:?}, not counted",
            r.episode,
            r.step,
            r.base_x,
            r.base_y,
            r.base_height
        );
    }
    assert!(rec.iter().all(|r| r.base_height > -0.2), "a base went through the terrain");
}

#[test]
fn evaluation_episodes_run_on_their_own_terrain_instances() {
    for kind in [TerrainKind::Hill, TerrainKind::Obstacle] {
        let (_, rec) = eval_records("assets/victims/flat.safetensors", kind, 2, 3);
        let (t0, t1) = (instance(kind, 3, 0), instance(kind, 3, 1));
        let mut differ = 0;
        for r in rec.iter().filter(|r| r.ground.is_finite()) {
            let own = if r.episode == 0 { &t0 } else { &t1 };
            let other = if r.episode == 0 { &t1 } else { &t0 };
            assert_eq!(Some(r.ground), own.surface(r.base_x, r.base_y), "{kind}: episode {} step {}", r.episode, r.step);
            differ += (other.surface(r.base_x, r.base_y) != Some(r.ground)) as usize;
        }
        assert!(differ > 20, "{kind}: the two episodes' terrains differ under only {differ} of their steps");
    }
}

#[test]
fn a_terrain_smaller_than_the_reach_is_an_error_naming_file_line_and_field() {
    let text = std::fs::read_to_string(asset("assets/terrains.ron")).unwrap();
    // (edit, the text on the line the error must name)
    for (from, to, at) in [
        ("half_size: 26.0, resolution", "half_size: 20.0, resolution", "half_size: 20.0"),
        ("height_max: 0.07, half_size: 26.0", "height_max: 0.07, half_size: 12.0", "half_size: 12.0"),
        // A faster robot needs larger terrains than the committed ones.
        ("max_speed: 6.0", "max_speed: 7.0", "half_size: 26.0, resolution"),
    ] {
        assert!(text.contains(from), "{from}");
        let bad = text.replace(from, to);
        let e = TerrainParams::parse(Path::new("small.ron"), bad.clone()).unwrap_err().to_string();
        let line = bad.lines().position(|l| l.contains(at)).unwrap() + 1;
        assert!(e.contains(&format!("small.ron:{line}:")) && e.contains("half_size") && e.contains("reach"), "{e}");
    }
    // And through the command line.
    let dir = std::env::temp_dir().join(format!("agmr-terrain-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("small.ron");
    std::fs::write(&file, text.replace("half_size: 26.0, resolution", "half_size: 20.0, resolution")).unwrap();
    let out = std::process::Command::new(common::repro())
        .args(["sim", "--terrain", "hill", "--terrain-params", file.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("small.ron:") && err.contains("half_size") && !err.contains("panicked"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_position_within_reach_has_a_surface() {
    let params = TerrainParams::default_params();
    let r = params.reach.radius();
    for kind in TerrainKind::ALL {
        let t = Terrain::build(kind, &params, &SeedKey::root(9), 0.8);
        let n = 60;
        for i in 0..=n {
            for j in 0..=n {
                let (x, y) = (-r + 2.0 * r * i as f32 / n as f32, -r + 2.0 * r * j as f32 / n as f32);
                let z = t.surface(x, y);
                assert!(z.is_some_and(|z| z.is_finite() && z.abs() < 1.0), "{kind} at ({x}, {y}): {z:?}");
            }
        }
    }
}
