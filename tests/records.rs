//! `repro eval --record` writes records.safetensors beside records.csv: the
//! same rows, and tensors that are what the victim saw and did (the Python
//! tests in python/tests check the same file from numpy).

mod common;

use agmr_repro::env::{ACT_DIM, OBS_DIM, OBS_NAMES};
use agmr_repro::nn::io::{self, Data};
use agmr_repro::rl::ppo::Agent;
use std::path::PathBuf;

#[test]
fn record_tensors_are_the_csv_rows_and_what_the_victim_saw_and_did() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let victim = root.join("assets/victims/flat.safetensors");
    let dir = std::env::temp_dir().join(format!("agmr-records-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    common::eval_flat_record(&dir, &["--attack", "pgd", "--episodes", "2"]);

    let l = io::load(&dir.join("records.safetensors")).unwrap();
    let Data::U32(episode) = &l.tensors["episode"].data else { panic!("episode is not u32") };
    let n = episode.len();
    let t = |name: &str, cols: usize| l.f32(name, &[n, cols]).unwrap().to_vec();
    let (raw, obs, adv, eta, action) =
        (t("obs_raw", OBS_DIM), t("obs", OBS_DIM), t("obs_adv", OBS_DIM), t("eta", OBS_DIM), t("action", ACT_DIM));
    assert!(!l.tensors.contains_key("mask") && !l.tensors.contains_key("beta"), "mask and beta are AGMR's");
    let meta: serde_json::Value = serde_json::from_str(l.meta_json.as_deref().unwrap()).unwrap();
    assert_eq!(
        (meta["format"].as_str(), meta["attack"].as_str(), meta["eps"].as_f64()),
        (Some("agmr-records/2"), Some("pgd"), Some(0.125))
    );
    assert_eq!(meta["victim_sha256"].as_str().unwrap(), agmr_repro::hash::sha256_file(&victim).unwrap());

    let (agent, _) = Agent::load(&victim).unwrap();
    assert_eq!(agent.norm.normalise(&raw), obs);
    assert_eq!(agent.policy.mean.infer(&adv, n), action);
    let diff: Vec<f32> = adv.iter().zip(&obs).map(|(a, s)| a - s).collect();
    assert_eq!(diff, eta);
    assert!(eta.iter().all(|e| e.abs() <= 0.125) && eta.iter().any(|&e| e != 0.0));

    // Row for row the CSV: episode, step and |eta| per dimension.
    let csv = std::fs::read_to_string(dir.join("records.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|c| *c == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), n);
    let Data::U32(step) = &l.tensors["step"].data else { panic!("step is not u32") };
    for (i, r) in rows.iter().enumerate() {
        assert_eq!((r[col("episode")].parse::<u32>().unwrap(), r[col("step")].parse::<u32>().unwrap()), (episode[i], step[i]));
        for (j, name) in OBS_NAMES.iter().enumerate() {
            assert_eq!(r[col(&format!("eta_{name}"))].parse::<f32>().unwrap(), eta[i * OBS_DIM + j].abs());
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
