//! `<run>/platform.ron`: the machine and build a run came from — CPU model
//! and ISA features, OS, rustc and crate versions, the source tree's git
//! commit and dirty state. It is written beside the run and kept out of
//! every hash and record: the results must not depend on it, and `repro
//! diff` shows both records when two runs come from different machines.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The platform record's name inside a run folder.
pub(crate) const PLATFORM_FILE: &str = "platform.ron";

/// The crates whose versions are recorded (from Cargo.lock at build time).
const CRATES: [&str; 8] = ["rapier3d", "parry3d", "nalgebra", "dfdx", "rand_chacha", "ron", "sha2", "plotters"];

/// The machine and build a run came from (`platform.ron`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Platform {
    /// The CPU model (`model name` of /proc/cpuinfo), or "unknown".
    pub(crate) cpu: String,
    /// The SIMD features the CPU reports (x86-64: sse4.2, avx, avx2, fma, avx512f).
    pub(crate) isa: Vec<String>,
    /// OS and architecture, distribution name and kernel release, comma-separated.
    pub(crate) os: String,
    /// The rustc version the binary was built with.
    pub(crate) rustc: String,
    /// This crate's version (Cargo.toml).
    pub(crate) agmr_repro: String,
    /// (name, version) of the key dependencies (rapier3d, dfdx, ron, ...), from Cargo.lock.
    pub(crate) crates: Vec<(String, String)>,
    /// `git rev-parse HEAD` of the source tree the binary was built from, read when the run ran.
    pub(crate) git_commit: String,
    /// Whether that tree had uncommitted changes to tracked files then.
    pub(crate) git_dirty: Option<bool>,
}

impl Platform {
    /// This machine and build.
    pub(crate) fn here() -> Platform {
        let system = |p: &str| crate::fsio::read_text(Path::new(p), crate::fsio::MAX_SYSTEM_BYTES, "system file");
        let cpu = system("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split_once(':')).map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let os_release = system("/etc/os-release")
            .ok()
            .and_then(|t| t.lines().find_map(|l| l.strip_prefix("PRETTY_NAME=")).map(|v| v.trim_matches('"').to_string()));
        let kernel = system("/proc/sys/kernel/osrelease").ok().map(|s| s.trim().to_string());
        let os = [Some(format!("{} {}", std::env::consts::OS, std::env::consts::ARCH)), os_release, kernel]
            .into_iter()
            .flatten()
            .collect::<Vec<_>>()
            .join(", ");
        let src = env!("CARGO_MANIFEST_DIR");
        let git = |args: &[&str]| {
            std::process::Command::new("git")
                .arg("-C")
                .arg(src)
                .args(args)
                .output()
                .ok()
                .filter(|o| o.status.success())
                .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        };
        Platform {
            cpu,
            isa: isa(),
            os,
            rustc: env!("AGMR_RUSTC_VERSION").to_string(),
            agmr_repro: env!("CARGO_PKG_VERSION").to_string(),
            crates: crate_versions(include_str!("../../Cargo.lock")),
            git_commit: git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into()),
            git_dirty: git(&["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty()),
        }
    }

    /// Whether two records describe different machines (CPU, ISA or OS).
    pub fn other_machine(&self, o: &Platform) -> bool {
        (&self.cpu, &self.isa, &self.os) != (&o.cpu, &o.isa, &o.os)
    }

    /// Writes the record as `<run>/platform.ron`.
    pub(crate) fn write(&self, run: &Path) -> Result<(), super::StageError> {
        let text = ron::ser::to_string_pretty(self, ron::ser::PrettyConfig::default())?;
        Ok(super::write(&run.join(PLATFORM_FILE), text.as_bytes())?)
    }

    /// (field, value) rows, as `repro report` shows them.
    pub(crate) fn rows(&self) -> Vec<(String, String)> {
        let crates = self.crates.iter().map(|(n, v)| format!("{n} {v}")).collect::<Vec<_>>().join(", ");
        let dirty = match self.git_dirty {
            Some(true) => "yes",
            Some(false) => "no",
            None => "unknown",
        };
        [
            ("cpu", self.cpu.clone()),
            ("isa", self.isa.join(" ")),
            ("os", self.os.clone()),
            ("rustc", self.rustc.clone()),
            ("agmr-repro", self.agmr_repro.clone()),
            ("crates", crates),
            ("git commit", self.git_commit.clone()),
            ("uncommitted changes", dirty.to_string()),
        ]
        .map(|(k, v)| (k.to_string(), v))
        .to_vec()
    }

    /// The record of a run, if it has a readable one.
    pub fn read(run: &Path) -> Option<Platform> {
        let t = super::verify::read_record(&run.join(PLATFORM_FILE), 1 << 16).ok()?;
        ron::from_str(&t).ok()
    }
}

#[allow(unreachable_code)]
fn isa() -> Vec<String> {
    #[cfg(target_arch = "x86_64")]
    {
        let mut v = Vec::new();
        macro_rules! f {
            ($($n:tt),*) => { $( if std::arch::is_x86_feature_detected!($n) { v.push($n.to_string()); } )* };
        }
        f!("sse4.2", "avx", "avx2", "fma", "avx512f");
        return v;
    }
    Vec::new()
}

/// `(name, version)` of [`CRATES`] in a Cargo.lock.
fn crate_versions(lock: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut name = None;
    for l in lock.lines() {
        if let Some(n) = l.strip_prefix("name = ") {
            name = Some(n.trim_matches('"').to_string());
        } else if let (Some(v), Some(n)) = (l.strip_prefix("version = "), name.take()) {
            if CRATES.contains(&n.as_str()) {
                out.push((n, v.trim_matches('"').to_string()));
            }
        }
    }
    out.sort();
    out
}
