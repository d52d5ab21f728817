//! The attack settings as stage keys, `plan.ron` and the metadata of
//! trained files record them: one flat record of prefixed fields, in the
//! order and with the omissions those files have always had.
//!
//! Why a second form: a stage's key hashes its config's text, and committed
//! adversaries and defences carry their settings in it, so a change of this
//! text would change every stored key and refuse every committed file
//! without changing a result. The spec and the code see [`AttackConfig`],
//! each method's settings under its name; this module is the one place that
//! maps the two. Config fields that are written out use it through
//! `#[serde(with = "crate::attack::wire")]` (or `wire::option`).
//!
//! A setting added later is written only when it is not at its default, so
//! a key that does not use it stays the one it had (NI-FGSM's own decay,
//! `ni_decay`, is written only when it differs from MI-FGSM's, which both
//! shared before each had its own).

use super::{agmr, agmr_fixed, di2fgsm, eotpgd, mad, mifgsm, tpgd, AttackConfig, BetaRule, DiTransform, EotNoise, EpsUnits, Reference};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The flat record; named as the struct it was, for `plan.ron`'s struct names.
#[derive(Serialize, Deserialize)]
#[serde(rename = "AttackConfig", deny_unknown_fields, default)]
struct Record {
    eps: f32,
    steps: usize,
    alpha_frac: f32,
    decay: f32,
    di_decay: f32,
    di_prob: f32,
    di_resize: f32,
    eot_iter: usize,
    eot_noise: EotNoise,
    eot_std: f32,
    tpgd_start_std: f32,
    grad_start_std: f32,
    agmr_scale: f32,
    agmr_p: f32,
    agmr_sample: bool,
    agmr_sample_action: bool,
    agmr_beta: BetaRule,
    #[serde(skip_serializing_if = "EpsUnits::is_normalised")]
    eps_units: EpsUnits,
    #[serde(skip_serializing_if = "Reference::is_mean")]
    reference: Reference,
    #[serde(skip_serializing_if = "DiTransform::is_state")]
    di_transform: DiTransform,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    agmr_oracle_dims: Vec<usize>,
    #[serde(skip_serializing_if = "is_default_topk")]
    agmr_topk: usize,
    #[serde(skip_serializing_if = "is_default_temperature")]
    mad_temperature: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    ni_decay: Option<f32>,
}

fn is_default_topk(k: &usize) -> bool {
    *k == agmr_fixed::TopkMask::default().k
}

fn is_default_temperature(t: &f32) -> bool {
    *t == mad::Sgld::default().temperature
}

impl Default for Record {
    fn default() -> Self {
        Record::from(&AttackConfig::default())
    }
}

impl From<&AttackConfig> for Record {
    fn from(c: &AttackConfig) -> Self {
        Record {
            eps: c.eps,
            steps: c.steps,
            alpha_frac: c.alpha_frac,
            decay: c.mifgsm.decay,
            di_decay: c.di2fgsm.decay,
            di_prob: c.di2fgsm.prob,
            di_resize: c.di2fgsm.resize,
            eot_iter: c.eotpgd.iter,
            eot_noise: c.eotpgd.noise,
            eot_std: c.eotpgd.std,
            tpgd_start_std: c.tpgd.start_std,
            grad_start_std: c.grad_start_std,
            agmr_scale: c.agmr.scale,
            agmr_p: c.agmr.p,
            agmr_sample: c.agmr.sample,
            agmr_sample_action: c.agmr.sample_action,
            agmr_beta: c.agmr.beta,
            eps_units: c.eps_units.clone(),
            reference: c.reference,
            di_transform: c.di2fgsm.transform,
            agmr_oracle_dims: c.agmr_oracle.dims.clone(),
            agmr_topk: c.agmr_topk.k,
            mad_temperature: c.mad.temperature,
            // Bit equality, so that what is read back is what was written.
            ni_decay: (c.nifgsm.decay.to_bits() != c.mifgsm.decay.to_bits()).then_some(c.nifgsm.decay),
        }
    }
}

impl From<Record> for AttackConfig {
    fn from(f: Record) -> Self {
        AttackConfig {
            eps: f.eps,
            eps_units: f.eps_units,
            steps: f.steps,
            alpha_frac: f.alpha_frac,
            grad_start_std: f.grad_start_std,
            reference: f.reference,
            mifgsm: mifgsm::Momentum { decay: f.decay },
            nifgsm: mifgsm::Momentum { decay: f.ni_decay.unwrap_or(f.decay) },
            di2fgsm: di2fgsm::Diversity { decay: f.di_decay, prob: f.di_prob, resize: f.di_resize, transform: f.di_transform },
            tpgd: tpgd::Start { start_std: f.tpgd_start_std },
            eotpgd: eotpgd::Expectation { iter: f.eot_iter, noise: f.eot_noise, std: f.eot_std },
            agmr: agmr::AgmrSettings {
                scale: f.agmr_scale,
                p: f.agmr_p,
                sample: f.agmr_sample,
                sample_action: f.agmr_sample_action,
                beta: f.agmr_beta,
            },
            agmr_oracle: agmr_fixed::OracleMask { dims: f.agmr_oracle_dims },
            agmr_topk: agmr_fixed::TopkMask { k: f.agmr_topk },
            mad: mad::Sgld { temperature: f.mad_temperature },
        }
    }
}

/// Writes `c` in the flat form (`#[serde(with = "crate::attack::wire")]`).
pub fn serialize<S: Serializer>(c: &AttackConfig, s: S) -> Result<S::Ok, S::Error> {
    Record::from(c).serialize(s)
}

/// Reads the flat form.
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<AttackConfig, D::Error> {
    Record::deserialize(d).map(AttackConfig::from)
}

/// The same for an `Option<AttackConfig>` (`#[serde(with = "crate::attack::wire::option")]`).
pub mod option {
    use super::{AttackConfig, Record};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Writes `None` or `Some(` the flat form `)`.
    pub fn serialize<S: Serializer>(c: &Option<AttackConfig>, s: S) -> Result<S::Ok, S::Error> {
        c.as_ref().map(Record::from).serialize(s)
    }

    /// Reads it back.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<AttackConfig>, D::Error> {
        Option::<Record>::deserialize(d).map(|f| f.map(AttackConfig::from))
    }
}
