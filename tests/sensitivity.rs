//! The attack settings the paper leaves open (`attack::AttackConfig`'s
//! `eps_units`, `reference`, `di_transform`) and AGMR with fixed masks
//! (`agmr-oracle`, `agmr-topk`), on the committed flat victim.

mod common;

fn root() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

use agmr_repro::attack::agmr::{agmr_grad, AgmrPolicy};
use agmr_repro::attack::units::RawView;
use agmr_repro::attack::{self, AttackConfig, DiTransform, EpsUnits, Method, Reference, Victim};
use agmr_repro::env::OBS_DIM;
use agmr_repro::rl::ppo::Agent;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn victim() -> Agent {
    Agent::load(&root().join("assets/victims/flat.safetensors")).unwrap().0
}

/// `rows` raw observations around the victim's running mean (a few beyond
/// the normaliser's clip, so the clipped gradient is exercised too).
fn raw_states(agent: &Agent, rows: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = &agent.norm;
    (0..rows * OBS_DIM)
        .map(|k| {
            let j = k % OBS_DIM;
            let z = attack::std_normal(&mut rng);
            let z = if k % 97 == 0 { 14.0 * z.signum() } else { 1.5 * z };
            (n.mean[j] + (n.var[j] + 1e-8).sqrt() * z as f64) as f32
        })
        .collect()
}

fn build(name: &str, cfg: &AttackConfig, seed: u64) -> Box<dyn attack::Attack> {
    let policy = AgmrPolicy::init(OBS_DIM, &mut ChaCha8Rng::seed_from_u64(7));
    attack::build(Method::parse(name).unwrap(), cfg, ChaCha8Rng::seed_from_u64(seed), Some(attack::Learned::Mask(policy))).unwrap().unwrap()
}

fn oracle_dims() -> Vec<usize> {
    vec![0, 1, 2, 6, 7, 8]
}

#[test]
fn raw_unit_attacks_stay_inside_the_raw_ball_exactly() {
    let agent = victim();
    let raw = raw_states(&agent, 24, 1);
    // A per-dimension budget with frozen dimensions (weight 0).
    let w: Vec<f32> = (0..OBS_DIM).map(|j| if j % 5 == 0 { 0.0 } else { 0.25 + 0.1 * j as f32 }).collect();
    for units in [EpsUnits::Raw, EpsUnits::PerDim(w)] {
        for eps in [0.04f32, 0.125, 0.3] {
            for name in Method::PAPER.iter().chain(&Method::VARIANTS).chain(&Method::RL).map(|m| m.name()) {
                let cfg = AttackConfig {
                    eps,
                    eps_units: units.clone(),
                    agmr_oracle: agmr_repro::attack::OracleMask { dims: oracle_dims() },
                    ..AttackConfig::default()
                };
                let weights = units.raw_weights(OBS_DIM).unwrap();
                let view = RawView::new(&agent, weights.clone());
                let p = build(name, &cfg, 3).perturb(&view, &view.to_z(&raw));
                let out = view.project_raw(&raw, &p.obs, eps);
                let mut moved = 0usize;
                for (k, (&a, &s)) in out.iter().zip(&raw).enumerate() {
                    let (d, b) = (a - s, eps * weights[k % OBS_DIM]);
                    assert!(d <= b && d >= -b, "{name} {units:?} eps {eps}: element {k} moved {d}, budget {b}");
                    if b == 0.0 {
                        assert_eq!(a.to_bits(), s.to_bits(), "{name}: a frozen dimension moved");
                    }
                    moved += (d != 0.0) as usize;
                }
                assert!(moved > out.len() / 4, "{name} {units:?} eps {eps}: only {moved} of {} elements moved", out.len());
            }
        }
    }
}

#[test]
fn the_raw_view_gradient_is_the_chain_rule_through_the_normaliser() {
    let agent = victim();
    let raw = raw_states(&agent, 4, 2);
    let view = RawView::new(&agent, vec![1.0; OBS_DIM]);
    let target = vec![0.0f32; 4 * 12];
    let wts = vec![1.0f32; 12];
    let (_, g) = view.sqdist_grad(&raw, &target, &wts);
    let slope = agent.norm.slope(&raw);
    let (_, gy) = agent.policy.sqdist_grad(&agent.norm.normalise(&raw), &target, &wts);
    let mut clipped = 0;
    for k in 0..raw.len() {
        assert_eq!(g[k].to_bits(), (gy[k] * slope[k]).to_bits());
        if slope[k] == 0.0 {
            clipped += 1;
        }
        // The slope is the normaliser's own: a central difference of it in
        // raw units, where the clip is not within reach.
        let j = k % OBS_DIM;
        let h = 1e-2 * (agent.norm.var[j] + 1e-8).sqrt() as f32;
        let norm1 = |x: f32| {
            let mut r = raw[k - j..k - j + OBS_DIM].to_vec();
            r[j] = x;
            agent.norm.normalise(&r)[j] as f64
        };
        if norm1(raw[k]).abs() < 9.0 {
            let fd = (norm1(raw[k] + h) - norm1(raw[k] - h)) / ((raw[k] + h) as f64 - (raw[k] - h) as f64);
            assert!((fd - slope[k] as f64).abs() <= 1e-3 * fd.abs(), "element {k}: finite difference {fd}, slope {}", slope[k]);
        }
    }
    assert!(clipped > 0, "the test states should reach the clip");
}

#[test]
fn the_oracle_mask_gives_exactly_beta_eps_on_its_dimensions() {
    let agent = victim();
    let obs = agent.norm.normalise(&raw_states(&agent, 16, 4));
    let eps = 0.125f32;
    let cfg = AttackConfig { eps, agmr_oracle: agmr_repro::attack::OracleMask { dims: oracle_dims() }, ..AttackConfig::default() };
    let p = build("agmr-oracle", &cfg, 5).perturb(&agent.policy, &obs);
    let attack::Masked { beta, mask } = p.masked.unwrap();
    let mut nonzero = 0;
    for (i, b) in beta.iter().enumerate() {
        assert!((0.5..=0.7311).contains(b), "beta {b} is outside Eq. 10's range");
        for j in 0..OBS_DIM {
            let k = i * OBS_DIM + j;
            let on = oracle_dims().contains(&j);
            assert_eq!(mask[k], if on { 1.0 } else { 0.0 });
            let want = if on { eps * b } else { eps * (1.0 - b) };
            let eta = (p.obs[k] - obs[k]).abs();
            // |eta| is the budget share exactly (up to the rounding of s + eta,
            // which the projection keeps inside), or 0 where g_j = 0.
            assert!(
                eta == 0.0 || (eta - want).abs() <= 2.0 * f32::EPSILON * obs[k].abs().max(1.0),
                "row {i} dim {j}: |eta| {eta}, want {want}"
            );
            nonzero += (eta != 0.0) as usize;
        }
    }
    assert!(nonzero > beta.len() * OBS_DIM / 2);
}

#[test]
fn the_top_k_mask_is_the_k_largest_gradient_dimensions() {
    let agent = victim();
    let obs = agent.norm.normalise(&raw_states(&agent, 8, 6));
    let cfg = AttackConfig { agmr_topk: agmr_repro::attack::TopkMask { k: 5 }, ..AttackConfig::default() };
    let p = build("agmr-topk", &cfg, 9).perturb(&agent.policy, &obs);
    // The same draws: n * obs_dim normals for s'.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let noise = attack::normals(&mut rng, obs.len());
    let g = agmr_grad(&agent.policy, &obs, &agent.policy.mean(&obs), &noise, cfg.agmr.scale);
    let mask = p.masked.unwrap().mask;
    for i in 0..8 {
        let (gr, mr) = (&g[i * OBS_DIM..(i + 1) * OBS_DIM], &mask[i * OBS_DIM..(i + 1) * OBS_DIM]);
        assert_eq!(mr.iter().filter(|&&m| m == 1.0).count(), 5);
        let smallest_in = (0..OBS_DIM).filter(|&j| mr[j] == 1.0).map(|j| gr[j].abs()).fold(f32::INFINITY, f32::min);
        let largest_out = (0..OBS_DIM).filter(|&j| mr[j] == 0.0).map(|j| gr[j].abs()).fold(0.0, f32::max);
        assert!(smallest_in >= largest_out, "row {i}: a masked |g| {smallest_in} below an unmasked {largest_out}");
    }
}

#[test]
fn a_sampled_reference_and_the_bounded_transform_change_the_attack() {
    let agent = victim();
    let obs = agent.norm.normalise(&raw_states(&agent, 8, 8));
    let run = |name: &str, cfg: &AttackConfig| build(name, cfg, 11).perturb(&agent.policy, &obs).obs;
    let base = AttackConfig::default();
    for name in ["fgsm", "pgd", "di2fgsm", "tpgd", "eotpgd", "agmr"] {
        let sampled = AttackConfig { reference: Reference::Sample, ..base.clone() };
        assert_ne!(run(name, &base), run(name, &sampled), "{name}: reference Sample changed nothing");
    }
    let bounded =
        AttackConfig { di2fgsm: agmr_repro::attack::Diversity { transform: DiTransform::Bounded, ..base.di2fgsm.clone() }, ..base.clone() };
    assert_ne!(run("di2fgsm", &base), run("di2fgsm", &bounded));
    // AGMR's own switch is the same setting.
    let a = AttackConfig { agmr: agmr_repro::attack::AgmrSettings { sample_action: true, ..base.agmr.clone() }, ..base.clone() };
    let b = AttackConfig { reference: Reference::Sample, ..base.clone() };
    assert_eq!(run("agmr", &a), run("agmr", &b));
}

/// A setting at its default is not written, so existing stage keys (and
/// goldens) stay; any other value is written, so it changes the key.
#[test]
fn every_new_setting_changes_the_key_and_its_default_changes_none() {
    // The form keys hash (`attack::wire`), not the spec's.
    #[derive(serde::Serialize)]
    struct Keyed(#[serde(with = "agmr_repro::attack::wire")] AttackConfig);
    let default = ron::ser::to_string(&Keyed(AttackConfig::default())).unwrap();
    assert!(default.contains("agmr_scale:0.1") && default.contains("eot_iter:2"), "not the flat form: {default}");
    for field in ["eps_units", "reference", "di_transform", "agmr_oracle_dims", "agmr_topk", "mad_temperature", "ni_decay"] {
        assert!(!default.contains(field), "{field} is written at its default: {default}");
    }
    let eval =
        ron::ser::to_string(&agmr_repro::spec::load(&root().join("specs/table2.ron")).unwrap().resolve("smoke").unwrap().evaluate).unwrap();
    for field in ["units", "diagnostics", "maturity"] {
        assert!(!eval.contains(field), "evaluate.{field} is written at its default: {eval}");
    }
    let plan = agmr_repro::spec::load(&root().join("specs/table2.ron")).unwrap().resolve("smoke").unwrap();
    let keys = |plan: &agmr_repro::spec::Plan| -> Vec<String> {
        agmr_repro::stage::graph(plan)
            .iter()
            .filter(|d| d.name.starts_with("eval-") && !d.name.contains("-none"))
            .map(|d| agmr_repro::stage::stage_key(d, &[]))
            .collect()
    };
    let before = keys(&plan);
    assert!(!before.is_empty());
    let changes: [fn(&mut agmr_repro::spec::Plan); 8] = [
        |p| p.evaluate.units = vec![EpsUnits::Raw],
        |p| p.evaluate.diagnostics = true,
        |p| p.attack.reference = Reference::Sample,
        |p| p.attack.di2fgsm.transform = DiTransform::Bounded,
        |p| p.attack.agmr_oracle.dims = vec![3],
        |p| p.attack.agmr_topk.k = 4,
        |p| p.attack.mad.temperature = 2.0,
        |p| p.attack.nifgsm.decay = 0.5,
    ];
    for (i, change) in changes.iter().enumerate() {
        let mut p = plan.clone();
        change(&mut p);
        let after = keys(&p);
        assert!(before.iter().zip(&after).all(|(a, b)| a != b), "change {i} left an evaluation key unchanged");
    }
}

/// AGMR in raw units attacks with a mask trained in raw units: every unit
/// "agmr" is evaluated in has its own adversary, trained with attack.eps in
/// that unit, and each AGMR evaluation reads its own unit's. A spec that
/// evaluates AGMR in normalised units alone keeps one adversary per terrain.
#[test]
fn each_budget_unit_of_agmr_has_its_own_adversary() {
    use agmr_repro::stage::{graph, StageConfig};
    let plan = agmr_repro::spec::load(&root().join("specs/sensitivity.ron")).unwrap().resolve("smoke").unwrap();
    let g = graph(&plan);
    let find = |n: &str| g.iter().find(|s| s.name == n).unwrap_or_else(|| panic!("no stage {n}"));
    for t in ["flat", "hill"] {
        for (units, suffix) in [(EpsUnits::Normalised, ""), (EpsUnits::Raw, "-raw")] {
            let name = format!("train-adversary-{t}{suffix}");
            let StageConfig::TrainAdversary { attack, .. } = &find(&name).config else { panic!("{name} is not a TrainAdversary stage") };
            assert_eq!(attack.eps_units, units, "{name}");
            for eps in ["0.125", "0.25"] {
                let eval = format!("eval-{t}-original-agmr-{eps}{suffix}");
                assert_eq!(find(&eval).attacker().unwrap(), name, "{eval}");
            }
        }
    }
    let table2 = agmr_repro::spec::load(&root().join("specs/table2.ron")).unwrap().resolve("smoke").unwrap();
    let adversaries: Vec<String> = graph(&table2).into_iter().filter(|s| s.name.starts_with("train-adversary")).map(|s| s.name).collect();
    assert_eq!(adversaries, ["train-adversary-flat", "train-adversary-hill", "train-adversary-obstacle"]);
}

/// The AGMR adversary's stage key and file hold only the attack settings its
/// training reads: at the paper scale the sensitivity study's normalised-unit
/// adversaries are table2's chain-0 ones (the same stage, trained once), though
/// the study sets the fixed masks' settings that table2 leaves at their
/// defaults; the budget, its unit and AGMR's own settings still tell
/// adversaries apart.
#[test]
fn the_sensitivity_adversaries_are_table2s_where_they_read_the_same() {
    use agmr_repro::stage::{graph, StageConfig};
    let load = |name: &str| agmr_repro::spec::load(&root().join(format!("specs/{name}.ron"))).unwrap().resolve("paper").unwrap();
    let (sens, table2) = (load("sensitivity"), load("table2"));
    assert_ne!(sens.attack.agmr_oracle, table2.attack.agmr_oracle, "the study no longer sets the oracle mask apart");
    let config = |plan: &agmr_repro::spec::Plan, name: &str| {
        let d = graph(plan).into_iter().find(|d| d.name == name).unwrap_or_else(|| panic!("no stage {name}"));
        ron::ser::to_string(&d.config).unwrap()
    };
    for t in ["flat", "hill", "obstacle"] {
        for stage in [format!("train-victim-{t}"), format!("train-adversary-{t}")] {
            assert_eq!(config(&sens, &stage), config(&table2, &stage), "{stage}");
        }
    }
    assert_ne!(config(&sens, "train-adversary-flat-raw"), config(&table2, "train-adversary-flat"));
    let g = graph(&sens);
    let StageConfig::TrainAdversary { adversary, seed, terrain, env, attack } =
        &g.iter().find(|d| d.name == "train-adversary-flat").unwrap().config
    else {
        panic!("train-adversary-flat is not a TrainAdversary stage")
    };
    let file = adversary.config(*seed, *terrain, env, &sens.attack);
    assert_eq!(&file.attack, attack, "the adversary's file records other settings than its key");
    assert_eq!(file.attack.agmr_oracle, AttackConfig::default().agmr_oracle);
    let mut scaled = sens.clone();
    scaled.attack.agmr.scale = 0.2;
    assert_ne!(config(&scaled, "train-adversary-flat"), config(&sens, "train-adversary-flat"), "AGMR's own setting left the key");
}

/// The paper scale's `learned_terrains: [flat]`: of what table2 does not
/// train, one raw-unit AGMR adversary on flat, at the adversary's full 2000
/// iterations; AGMR in raw units is evaluated there alone, every other attack
/// in both units everywhere, and no evaluation reads a network the graph
/// does not train.
#[test]
fn the_paper_scale_trains_one_raw_unit_adversary_on_flat() {
    use agmr_repro::stage::{graph, StageConfig};
    let plan = agmr_repro::spec::load(&root().join("specs/sensitivity.ron")).unwrap().resolve("paper").unwrap();
    let g = graph(&plan);
    let trained: Vec<&str> =
        g.iter().map(|d| d.name.as_str()).filter(|n| n.starts_with("train-") && !n.starts_with("train-victim-")).collect();
    assert_eq!(trained, ["train-adversary-flat", "train-adversary-flat-raw", "train-adversary-hill", "train-adversary-obstacle"]);
    let StageConfig::TrainAdversary { attack, adversary, .. } = &g.iter().find(|d| d.name == "train-adversary-flat-raw").unwrap().config
    else {
        panic!("train-adversary-flat-raw is not a TrainAdversary stage")
    };
    assert_eq!((&attack.eps_units, adversary.iterations), (&EpsUnits::Raw, 2000));
    let has = |n: &str| g.iter().any(|d| d.name == n);
    assert!(has("eval-flat-original-agmr-0.125-raw") && has("eval-flat-original-agmr-0.125"));
    for t in ["hill", "obstacle"] {
        assert!(!has(&format!("eval-{t}-original-agmr-0.125-raw")), "{t}");
        assert!(has(&format!("eval-{t}-original-agmr-0.125")) && has(&format!("eval-{t}-original-pgd-0.125-raw")), "{t}");
    }
    for (i, d) in g.iter().enumerate() {
        for input in d.victim().ok().into_iter().chain(d.attacker().ok()) {
            assert!(g[..i].iter().any(|e| e.name == input), "{} reads {input}, which is not trained before it", d.name);
        }
    }
}

/// `evaluate.diagnostics`: a second draw of the attack from the same stream
/// agrees on every sign; an independent draw of the random attack on about
/// half; neither changes the evaluation's results.
#[test]
fn diagnostics_measure_sign_agreement_and_change_no_result() {
    use agmr_repro::env::{EnvBuilder, EnvConfig};
    use agmr_repro::eval::{evaluate, Attacked};
    use agmr_repro::seed::SeedKey;
    use agmr_repro::terrain::TerrainKind;
    let agent = victim();
    let root = SeedKey::root(0);
    let builder = EnvBuilder::new(TerrainKind::Flat, &root.child("terrain")).config(EnvConfig { max_steps: 30, ..EnvConfig::default() });
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let run = |name: &str, second: Option<u64>| {
        let cfg = AttackConfig::default();
        let mut ctrl = Attacked::new(&agent, Some(build(name, &cfg, 1)), false);
        if let Some(seed) = second {
            ctrl = ctrl.diagnostics(build(name, &cfg, seed));
        }
        let s = evaluate(&builder, 2, 100, &root.child("eval"), &pool, &mut ctrl, None).unwrap();
        (s.reward_mean, s.falls, ctrl.diagnostic_summary())
    };
    for name in ["random", "pgd"] {
        let (r, f, none) = run(name, None);
        assert!(none.is_none());
        let (r_same, f_same, same) = run(name, Some(1));
        let (r_other, f_other, other) = run(name, Some(2));
        assert_eq!((r.to_bits(), f), (r_same.to_bits(), f_same), "{name}: the diagnostics changed the result");
        assert_eq!((r.to_bits(), f), (r_other.to_bits(), f_other));
        let (same, other) = (same.unwrap(), other.unwrap());
        assert_eq!(same.sign_agreement, 1.0, "{name}: the same stream must agree on every sign");
        assert!(same.action_shift_rms > 0.0 && same.action_shift_rms == other.action_shift_rms);
        if name == "random" {
            assert!((0.45..0.55).contains(&other.sign_agreement), "random: agreement {}", other.sign_agreement);
        }
    }
}

/// The committed flat victim's own observations along 2 evaluation episodes
/// (raw, every 10th control step).
fn rollout_states(agent: &Agent) -> Vec<f32> {
    struct Capture<'a> {
        agent: &'a Agent,
        obs: Vec<f32>,
        step: usize,
    }
    impl agmr_repro::eval::Controller for Capture<'_> {
        fn act(&mut self, obs: &[f32], _: &[usize]) -> Result<Vec<f32>, agmr_repro::eval::EvalError> {
            if self.step.is_multiple_of(10) {
                self.obs.extend_from_slice(obs);
            }
            self.step += 1;
            Ok(self.agent.act(obs))
        }
    }
    let root = agmr_repro::seed::SeedKey::root(0);
    let builder = agmr_repro::env::EnvBuilder::new(agmr_repro::terrain::TerrainKind::Flat, &root.child("terrain"));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let mut c = Capture { agent, obs: Vec::new(), step: 0 };
    agmr_repro::eval::evaluate(&builder, 2, 10, &root.child("eval"), &pool, &mut c, None).unwrap();
    c.obs
}

/// On the real victim's real states, each RL attack moves the objective it
/// targets further than a random corner of the same ball: MAD the policy's
/// KL, the critic attack the victim's value (down).
#[test]
fn rl_attacks_move_their_objective_on_the_victims_own_states() {
    let agent = victim();
    let s = agent.norm.normalise(&rollout_states(&agent));
    let n = s.len() / OBS_DIM;
    assert!(n >= 60, "{n} states");
    let cfg = AttackConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let corner: Vec<f32> =
        s.iter().map(|&x| attack::project(x, x + attack::uniform_sym(&mut rng, 1.0).signum() * cfg.eps, cfg.eps)).collect();
    let mean = |x: &[f32]| x.iter().map(|&y| y as f64).sum::<f64>() / x.len() as f64;
    let w = attack::mad::weights(&agent.std());
    let kl = |x: &[f32]| agent.sqdist_grad(x, &agent.mean(&s), &w).0;
    let mad = build("mad", &cfg, 32).perturb_checked(&agent, &s).unwrap().obs;
    let (m, r) = (mean(&kl(&mad)), mean(&kl(&corner)));
    assert!(m > 2.0 * r, "MAD: mean KL {m:.4} vs random corner {r:.4}");
    let value = |x: &[f32]| agent.value_grad(x).unwrap().0;
    let critic = build("critic", &cfg, 33).perturb_checked(&agent, &s).unwrap().obs;
    let (clean, attacked, random) = (value(&s), value(&critic), value(&corner));
    let lower = attacked.iter().zip(&clean).filter(|(a, c)| a < c).count() as f64 / n as f64;
    let (drop, drop_random) = (mean(&clean) - mean(&attacked), mean(&clean) - mean(&random));
    assert!(
        lower >= 0.95 && drop > 2.0 * drop_random.abs(),
        "critic: V below clean on {lower:.2} of states; drop {drop:.3} vs random {drop_random:.3}"
    );
    println!("{n} states; MAD: mean KL {m:.4} vs random corner {r:.4}; critic: V below clean on {lower:.2}, drop {drop:.3} vs random {drop_random:.3}");
}

/// The realised perturbation of an evaluation: every step's L-inf within the
/// budget and its largest equal to the largest |eta_j|, Random moving every
/// dimension (its L-inf near eps, the max of 34 uniforms) and PGD fewer at a
/// larger L2, the raw norms the normalised ones scaled by the normaliser,
/// and a raw budget measured in raw units; nothing for the clean victim.
#[test]
fn the_realised_perturbation_is_measured_in_both_units() {
    use agmr_repro::env::{EnvBuilder, EnvConfig};
    use agmr_repro::eval::{evaluate, Attacked};
    use agmr_repro::seed::SeedKey;
    use agmr_repro::terrain::TerrainKind;
    let agent = victim();
    let root = SeedKey::root(0);
    let builder = EnvBuilder::new(TerrainKind::Flat, &root.child("terrain")).config(EnvConfig { max_steps: 30, ..EnvConfig::default() });
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let run = |name: Option<&str>, cfg: &AttackConfig| {
        let mut ctrl = Attacked::new(&agent, name.map(|n| build(n, cfg, 1)), false);
        if name.is_some() {
            ctrl = ctrl.units(&cfg.eps_units, cfg.eps);
        }
        evaluate(&builder, 2, 100, &root.child("eval"), &pool, &mut ctrl, None).unwrap();
        (ctrl.realised(), ctrl.max_abs_perturbation)
    };
    let cfg = AttackConfig::default();
    let eps = f64::from(cfg.eps);
    let (none, _) = run(None, &cfg);
    assert_eq!(none.steps, 0);
    let scales: Vec<f64> = agent.norm.var.iter().map(|v| (v + 1e-8).sqrt()).collect();
    let (lo, hi) = (scales.iter().cloned().fold(f64::MAX, f64::min), scales.iter().cloned().fold(0.0, f64::max));
    let mut l2 = Vec::new();
    for name in ["random", "pgd"] {
        let (r, max_abs) = run(Some(name), &cfg);
        assert_eq!(r.steps, 60, "{name}: 2 episodes of 30 attacked steps");
        assert_eq!(r.linf_max, f64::from(max_abs), "{name}");
        assert!(r.linf_mean > 0.0 && r.linf_mean <= r.linf_max && r.linf_max <= eps * (1.0 + 1e-6), "{name}: {r:?}");
        assert!(r.l2_mean >= r.linf_mean && r.l2_max <= eps * (OBS_DIM as f64).sqrt() * (1.0 + 1e-6), "{name}: {r:?}");
        assert!(r.raw_linf_mean >= lo * r.linf_mean * 0.999 && r.raw_linf_mean <= hi * r.linf_mean * 1.001, "{name}: {r:?}");
        if name == "random" {
            assert!(r.moved_frac > 0.99 && r.linf_mean > 0.9 * eps, "random: {r:?}");
        }
        l2.push(r.l2_mean);
    }
    assert_ne!(l2[0], l2[1]);
    // A raw budget: eps in raw units, so the raw L-inf is the budget's.
    let raw = AttackConfig { eps_units: EpsUnits::Raw, eps: 0.05, ..AttackConfig::default() };
    let (r, _) = run(Some("pgd"), &raw);
    assert_eq!((r.raw_linf_mean, r.raw_linf_max), (r.linf_mean, r.linf_max));
    assert!(r.raw_linf_max <= 0.05 * (1.0 + 1e-6) && r.raw_linf_mean > 0.0, "{r:?}");
}

/// A scale's `learned_terrains` keeps SA-RL, PA-AD, robust Sarsa and the
/// raw-unit AGMR adversary to its terrains: the smoke scale with flat alone
/// trains none of them on hill, evaluates none of them there, and its
/// tables leave their columns out with a note that names them.
#[test]
fn learned_terrains_train_and_evaluate_the_learned_attacks_there_alone() {
    use common::runs::{list, modified_spec, read, remove, run_spec, tmp};
    let dir = tmp("learned-terrains");
    let at = "terrains: Some([flat, hill]),";
    let spec = modified_spec(&dir, "sensitivity", at, &format!("{at} learned_terrains: Some([flat]),"));
    // The maturity snapshots the smoke scale evaluates, where the spec's paths find them.
    for t in ["flat", "hill"] {
        let (from, to) = (root().join(format!("assets/victims/maturity/{t}")), dir.join(format!("assets/victims/maturity/{t}")));
        std::fs::create_dir_all(&to).unwrap();
        for f in ["iter-000100.safetensors", "iter-000100.safetensors.sha256"] {
            std::fs::copy(from.join(f), to.join(f)).unwrap();
        }
    }
    let out = dir.join("run");
    run_spec(&spec, &out, 2, &[]);
    let stages = list(&out.join("stages"));
    for learned in ["sarl", "paad", "sarsa"] {
        assert!(stages.contains(&format!("train-{learned}-flat")), "{stages:?}");
        assert!(stages.contains(&format!("eval-flat-original-{learned}-0.125-raw")), "{stages:?}");
        assert!(!stages.iter().any(|s| s.starts_with("train-") && s.contains(learned) && s.contains("hill")), "{stages:?}");
        assert!(!stages.iter().any(|s| s.starts_with(&format!("eval-hill-original-{learned}-"))), "{stages:?}");
    }
    assert!(stages.contains(&"train-adversary-flat-raw".to_string()) && !stages.contains(&"train-adversary-hill-raw".to_string()));
    assert!(stages.contains(&"eval-hill-original-agmr-0.125".to_string()));
    assert!(!stages.contains(&"eval-hill-original-agmr-0.125-raw".to_string()));
    let md = read(&out.join("sensitivity.md"));
    let section = |title: &str| {
        let from = md.find(title).unwrap_or_else(|| panic!("no {title:?} in sensitivity.md"));
        let text = &md[from..];
        text[..text[3..].find("### ").map_or(text.len(), |e| e + 3)].to_string()
    };
    let hill = section("### Sensitivity, hill, eps in raw units");
    assert!(!hill.contains("| R / F AGMR |") && !hill.contains("R / F SA-RL") && hill.contains("R / F PGD"), "{hill}");
    assert!(hill.contains("it trains them on flat alone): AGMR, SA-RL, PA-AD, Robust Sarsa."), "{hill}");
    let flat = section("### Sensitivity, flat, eps in raw units");
    assert!(flat.contains("R / F AGMR |") && flat.contains("R / F SA-RL") && !flat.contains("Not evaluated"), "{flat}");
    remove([dir]);
}
