//! `repro run SPEC`, `repro diff DIR_A DIR_B` and `repro audit RUN_DIR`.

use agmr_repro::spec;
use agmr_repro::stage::diff::{diff_dirs_noting, DiffVerdict};
use agmr_repro::stage::{self, estimate, Event, Executor, RunOptions};
use anyhow::bail;
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct RunArgs {
    /// The spec file (e.g. specs/smoke.ron).
    #[arg(value_parser = super::bounds::data_file())]
    spec: PathBuf,
    /// Scale: paper, reduced, smoke (default: the spec's default_scale).
    #[arg(long)]
    scale: Option<String>,
    /// Run folder (default: runs/<spec>-<scale>): new, empty, or a run folder; one run at a time.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Threads of each stage (default: the cores divided among the --jobs); results do not depend on it.
    #[arg(long, value_parser = super::bounds::threads())]
    threads: Option<usize>,
    /// Stages computed at once, each as soon as its inputs are (local executor); results do not depend on it.
    #[arg(long, default_value_t = 1, value_parser = super::bounds::threads())]
    jobs: usize,
    /// Where the stages are computed: in this process, or one Slurm job per stage (the run folder must be on a file system every node sees).
    #[arg(long, value_enum, default_value_t = ExecutorKind::Local)]
    executor: ExecutorKind,
    /// Slurm partition of every job (default: the cluster's default).
    #[arg(long)]
    partition: Option<String>,
    /// Another sbatch argument for every job, e.g. --sbatch-arg=--time=04:00:00 (repeatable).
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    sbatch_args: Vec<String>,
    /// CPUs of each Slurm job (--cpus-per-task), and the threads its stage uses (default: 1).
    #[arg(long, value_parser = super::bounds::threads())]
    cpus_per_stage: Option<usize>,
    /// Recompute every stage (first delete the stage folders this program
    /// wrote; a folder holding another file stops the run, naming it).
    #[arg(long)]
    fresh: bool,
    /// Compare manifest and results with golden/<spec>.<scale>.*.snap; non-zero exit on any difference.
    #[arg(long)]
    check: bool,
    /// Write this run's manifest and results as the golden files of this spec and scale.
    #[arg(long, conflicts_with = "check")]
    bless: bool,
    /// Another run folder whose stored stages may stand in for this run's:
    /// a stage is taken from it only when its key matches and every file
    /// still has its sha256 (repeatable).
    #[arg(long, value_name = "RUN_DIR")]
    reuse: Vec<PathBuf>,
    /// No progress lines.
    #[arg(long, short)]
    quiet: bool,
    /// List the stages the run would compute or reuse, each with an
    /// estimate of its wall time here, and the total; run nothing.
    #[arg(long, conflicts_with_all = ["check", "bless", "fresh"])]
    plan: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ExecutorKind {
    Local,
    Slurm,
}

/// Says so before a run whose estimated time passes an hour, naming the
/// spec's largest scale that fits in one.
fn warn_if_long(loaded: &spec::LoadedSpec, scale: &str, plan: &spec::Plan, threads: usize, jobs: usize) -> anyhow::Result<()> {
    let est = estimate::wall(&stage::graph(plan), threads, jobs);
    if est <= 3600.0 {
        return Ok(());
    }
    let mut fits: Option<(f64, String)> = None;
    for name in loaded.spec().scales.keys().filter(|n| n.as_str() != scale) {
        let s = estimate::wall(&stage::graph(&loaded.resolve(name)?), threads, jobs);
        if s <= 3600.0 && fits.as_ref().is_none_or(|(best, _)| s > *best) {
            fits = Some((s, name.clone()));
        }
    }
    eprintln!(
        "warning: the {scale} scale is estimated at {} on a 2-core machine, {jobs} job{} of {threads} thread{} (stages already stored are not recomputed).",
        estimate::human(est),
        if jobs == 1 { "" } else { "s" },
        if threads == 1 { "" } else { "s" }
    );
    if let Some((s, name)) = fits {
        eprintln!("         `--scale {name}` takes about {}. Interrupted runs resume where they stopped.", estimate::human(s));
    }
    Ok(())
}

/// `--plan`: every stage with where it stands and its estimated wall time.
fn print_plan(
    spec: &Path,
    scale: &str,
    plan: &spec::Plan,
    out: &Path,
    reuse: &[PathBuf],
    threads: usize,
    jobs: usize,
) -> anyhow::Result<()> {
    let rows = stage::standing(plan, out, reuse);
    let width = rows.iter().map(|(d, _)| d.name.len()).max().unwrap_or(5);
    let at_once = if jobs > 1 { format!(", up to {jobs} stages at once") } else { String::new() };
    let plural = if threads == 1 { "" } else { "s" };
    outln!("plan of repro run {} --scale {scale} --out {} ({threads} thread{plural}{at_once})", spec.display(), out.display());
    outln!("{:<width$}  {:<20}  estimate", "stage", "status");
    let (mut todo, mut all) = (Vec::new(), Vec::new());
    for (def, at) in &rows {
        let est = estimate::seconds(def, threads);
        all.push(est);
        let (status, left) = match at {
            stage::Standing::Stored => ("stored".to_string(), 0.0),
            stage::Standing::In(dir) => (format!("in {}", dir.display()), 0.0),
            stage::Standing::Resumes { done, of } => {
                (format!("resumes at {done}/{of}"), est * (1.0 - *done as f64 / (*of).max(1) as f64).max(0.0))
            }
            stage::Standing::ToRun => ("to run".to_string(), est),
        };
        todo.push(left);
        outln!("{:<width$}  {status:<20}  {}", def.name, estimate::human(left));
    }
    let defs: Vec<stage::StageDef> = rows.iter().map(|(d, _)| d.clone()).collect();
    let (todo, all) = (estimate::makespan(&defs, &todo, jobs), estimate::makespan(&defs, &all, jobs));
    let count = |f: fn(&stage::Standing) -> bool| rows.iter().filter(|(_, at)| f(at)).count();
    let stored = count(|at| matches!(at, stage::Standing::Stored | stage::Standing::In(_)));
    let resumed = count(|at| matches!(at, stage::Standing::Resumes { .. }));
    let resumes = if resumed > 0 { format!(", {resumed} resume from their checkpoints") } else { String::new() };
    outln!(
        "{} stages, {stored} stored{resumes}; to run: about {} (all from scratch: {}), estimated from rates measured on a 2-core machine",
        rows.len(),
        estimate::human(todo),
        estimate::human(all)
    );
    Ok(())
}

/// The run options of `repro run` and `repro stage`; every `--reuse` folder must be a run folder.
fn options(threads: usize, executor: Executor, base: PathBuf, reuse: &[PathBuf], fresh: bool, quiet: bool) -> anyhow::Result<RunOptions> {
    for r in reuse {
        if !r.is_dir() {
            bail!("--reuse {}: no such folder", r.display());
        }
        if !stage::clean::is_run_folder(r) {
            bail!("--reuse {}: not a run folder (no manifest.ron, plan.ron or repro.lock of a run)", r.display());
        }
        // Its stages are reused only as far as a record there vouches for
        // them (stage::cache): say why the rest are computed again.
        if !quiet && !r.join("manifest.ron").exists() {
            eprintln!(
                "note: --reuse {}: its run has not finished (no manifest.ron); a stage there is reused only once a stage stored there was computed from it",
                r.display()
            );
        }
    }
    Ok(RunOptions {
        threads,
        executor,
        base,
        reuse: reuse.to_vec(),
        fresh,
        progress: !quiet,
        log: Box::new(move |m: &str| {
            if !quiet {
                eprintln!("{m}");
            }
        }),
    })
}

#[derive(Args)]
pub struct StageArgs {
    /// A run folder with its plan.ron (as repro run writes it).
    run: PathBuf,
    /// The stage to compute (a name in plan.ron's graph, as repro run --plan lists them).
    name: String,
    /// Threads; results do not depend on it.
    #[arg(long, value_parser = super::bounds::threads())]
    threads: Option<usize>,
    /// The spec's folder, which committed victim paths are relative to.
    #[arg(long, default_value = "specs")]
    base: PathBuf,
    /// Another run folder whose stored stage may stand in for this one (repeatable).
    #[arg(long, value_name = "RUN_DIR")]
    reuse: Vec<PathBuf>,
    /// No progress lines.
    #[arg(long, short)]
    quiet: bool,
}

/// `repro stage RUN_DIR NAME`: computes (or verifies) one stage; prints its record.
pub fn stage_cmd(a: StageArgs) -> anyhow::Result<()> {
    let threads = super::threads(a.threads);
    let opts = options(threads, Executor::Local { jobs: 1 }, a.base.clone(), &a.reuse, false, a.quiet)?;
    let (rec, events) = stage::one(&a.run, &a.name, &opts)?;
    warn(&events);
    let done = if events.iter().any(|e| matches!(e, Event::Computed(_))) { "computed" } else { "stored" };
    outln!(
        "{}",
        ron::ser::to_string_pretty(&StageLine { stage: &rec.name, key: &rec.key, status: done, digest: rec.digest() }, Default::default())?
    );
    Ok(())
}

#[derive(serde::Serialize)]
struct StageLine<'a> {
    stage: &'a str,
    key: &'a str,
    status: &'a str,
    digest: String,
}

/// The warnings of a run's events: stored outputs that failed verification.
fn warn(events: &[Event]) {
    for e in events {
        match e {
            Event::Corrupted { stage, file, why } => {
                eprintln!("warning: stage {stage}: stored {file} failed verification ({why}); it was recomputed")
            }
            Event::Rejected { stage, from, file, why } => {
                eprintln!("warning: stage {stage}: {file} in {} failed verification ({why}); not reused", from.display())
            }
            _ => {}
        }
    }
}

/// 0 on success, 1 when `--check` finds a difference.
pub fn run_cmd(a: RunArgs) -> anyhow::Result<i32> {
    let loaded = spec::load(&a.spec)?;
    let scale = a.scale.clone().unwrap_or_else(|| loaded.spec().default_scale.clone());
    let plan = loaded.resolve(&scale)?;
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-{scale}", loaded.name)));
    let slurm = a.executor == ExecutorKind::Slurm;
    if !slurm && (a.partition.is_some() || !a.sbatch_args.is_empty() || a.cpus_per_stage.is_some()) {
        bail!("--partition, --sbatch-arg and --cpus-per-stage are for --executor slurm");
    }
    if slurm && a.threads.is_some() {
        bail!("--threads is for the local executor: with --executor slurm each stage's job uses --cpus-per-stage threads");
    }
    let cpus_per_stage = a.cpus_per_stage.unwrap_or(1);
    if slurm && a.jobs != 1 {
        bail!("--jobs is for the local executor: with --executor slurm every stage is a job, and the cluster decides how many run at once");
    }
    let threads = match (slurm, a.threads) {
        (true, _) => cpus_per_stage,
        (false, Some(t)) => t,
        (false, None) => (super::threads(None) / a.jobs).max(1),
    };
    let executor = if slurm {
        Executor::Slurm(stage::slurm::SlurmOptions {
            partition: a.partition.clone(),
            sbatch_args: a.sbatch_args.clone(),
            cpus_per_stage,
            poll: std::time::Duration::from_millis(200),
        })
    } else {
        Executor::Local { jobs: a.jobs }
    };
    let base = a.spec.parent().map(Path::to_path_buf).unwrap_or_default();
    let opts = options(threads, executor, base, &a.reuse, a.fresh, a.quiet)?;
    if a.plan {
        print_plan(&a.spec, &scale, &plan, &out, &a.reuse, threads, a.jobs)?;
        return Ok(0);
    }
    let per = |what: &str| format!("{threads} {what}{}", if threads == 1 { "" } else { "s" });
    let how = match (slurm, a.jobs) {
        (true, _) => format!("one Slurm job per stage, {} each", per("CPU")),
        (false, 1) => per("thread"),
        (false, j) => format!("up to {j} stages at once, {} each", per("thread")),
    };
    eprintln!("repro run {} --scale {scale} -> {} ({how})", a.spec.display(), out.display());
    warn_if_long(&loaded, &scale, &plan, threads, a.jobs)?;
    let o = stage::run(&plan, &out, opts)?;
    warn(&o.events);
    let reused = o.events.iter().filter(|e| matches!(e, Event::Reused(_) | Event::Copied { .. })).count();
    outln!("(");
    outln!("    spec: {:?},", loaded.name);
    outln!("    scale: {scale:?},");
    outln!("    out: {:?},", out.display().to_string());
    outln!("    stages: {}, reused: {reused},", o.manifest.stages.len());
    outln!("    manifest_sha256: {:?},", agmr_repro::hash::sha256_bytes(o.manifest_text.as_bytes()));
    outln!("    results_sha256: {:?},", o.manifest.results_sha256);
    outln!("    wall_s: {:.2},", o.timings.total_s);
    outln!(")");
    // A run resumed over several invocations took the sum of their rows.
    match stage::journal::wall(&out) {
        Ok(Some(w)) if w.invocations > 1 && !a.quiet => {
            eprintln!("the whole run: {w} ({})", out.join(stage::journal::JOURNAL_FILE).display())
        }
        Ok(_) => {}
        Err(e) => eprintln!("warning: {e}"),
    }
    let golden = super::golden::Golden::new(&a.spec, &loaded.name, &scale);
    if a.bless {
        golden.bless(&o)?;
    }
    if a.check {
        if let Some(report) = golden.check(&o)? {
            eprintln!("--check failed for {} at scale {scale}:\n{report}", loaded.name);
            return Ok(1);
        }
        eprintln!("check: manifest and results equal the golden files of {} at scale {scale}", loaded.name);
    }
    Ok(0)
}

#[derive(Args)]
pub struct PublishArgs {
    /// A finished run folder (with its manifest.ron).
    run: PathBuf,
    /// The assets folder: the files go to ASSETS/{victims,adversaries,defences}/SET/.
    #[arg(long, default_value = "assets")]
    assets: PathBuf,
    /// The set's folder name under each kind, e.g. paper.
    #[arg(long)]
    set: String,
    /// The spec's folder, which the printed paths are relative to.
    #[arg(long, default_value = "specs")]
    base: PathBuf,
    /// Replace a file at a destination that holds other bytes.
    #[arg(long)]
    force: bool,
}

/// `repro publish RUN --set NAME`: writes the committed files, reports each
/// on stderr, and prints the scale's three lists on stdout.
pub fn publish_cmd(a: PublishArgs) -> anyhow::Result<()> {
    let safe = |c: char| c.is_ascii_alphanumeric() || c == '-' || c == '_';
    if a.set.is_empty() || a.set.len() > 64 || !a.set.chars().all(safe) {
        bail!("--set {:?}: a folder name of 1 to 64 letters, digits, '-' or '_'", a.set);
    }
    if !a.base.is_dir() {
        bail!("--base {}: no such folder (the spec's folder, which committed paths are relative to)", a.base.display());
    }
    let p = stage::publish::publish(&a.run, &a.assets, &a.set, a.force)?;
    for e in &p.entries {
        eprintln!("{} {} ({})", if e.written { "wrote" } else { "kept, the same bytes:" }, e.file.display(), e.stage);
    }
    for l in &p.left {
        eprintln!("note: {l}");
    }
    for field in ["victim_files", "adversary_files", "defended_files"] {
        let mine: Vec<_> = p.entries.iter().filter(|e| e.field == field).collect();
        if mine.is_empty() {
            continue;
        }
        outln!("{field}: Some([");
        for e in mine {
            let path = stage::publish::relative(&a.base, &e.file)
                .ok_or_else(|| anyhow::anyhow!("{}: cannot be named relative to --base {}", e.file.display(), a.base.display()))?;
            outln!("    {}", e.ron(&path));
        }
        outln!("]),");
    }
    Ok(())
}

#[derive(Args)]
pub struct DiffArgs {
    a: PathBuf,
    b: PathBuf,
}

/// Prints "identical" (exit 0) or the first divergence (exit 1).
pub fn diff_cmd(a: DiffArgs) -> anyhow::Result<i32> {
    use agmr_repro::stage::platform::Platform;
    let verdict = diff_dirs_noting(&a.a, &a.b, &mut |n: &str| eprintln!("note: {n}"))?;
    if let (Some(pa), Some(pb)) = (Platform::read(&a.a), Platform::read(&a.b)) {
        if pa.other_machine(&pb) {
            eprintln!("the runs come from different machines:\n  A: {pa:?}\n  B: {pb:?}");
        }
    }
    match verdict {
        DiffVerdict::Identical => {
            outln!("identical");
            Ok(0)
        }
        DiffVerdict::Differ(s) => {
            print!("{s}");
            Ok(1)
        }
    }
}

#[derive(Args)]
pub struct AuditArgs {
    /// The run folder.
    dir: PathBuf,
    /// Re-execute every stage, training included (as long as the run took).
    #[arg(long, conflicts_with = "stage")]
    all: bool,
    /// Re-execute only this stage.
    #[arg(long, value_name = "NAME")]
    stage: Option<String>,
    /// Threads (default: all cores); results do not depend on it.
    #[arg(long, value_parser = super::bounds::threads())]
    threads: Option<usize>,
}

/// Prints a verdict per stage; exit 0 when every one holds, 1 otherwise.
pub fn audit_cmd(a: AuditArgs) -> anyhow::Result<i32> {
    use agmr_repro::stage::audit::{audit, Scope, StageVerdict};
    let scope = match (&a.stage, a.all) {
        (Some(n), _) => Scope::Stage(n.clone()),
        (None, true) => Scope::All,
        (None, false) => Scope::Default,
    };
    let t0 = std::time::Instant::now();
    let r = audit(&a.dir, &scope, super::threads(a.threads), &mut |l: &str| {
        // A closed pipe shows at the next line printed below, which ends the command.
        let _ = std::io::Write::write_fmt(&mut std::io::stdout().lock(), format_args!("{l}\n"));
    })?;
    for p in &r.top {
        outln!("{p}");
    }
    outln!("{:<40} {}", "results.ron", r.results);
    let count = |f: &dyn Fn(&StageVerdict) -> bool| r.stages.iter().filter(|s| f(&s.verdict)).count();
    outln!(
        "audit of {}: {} stages: {} verified, {} recomputed-identical, {} tampered, {} stale code version; {} other problem(s); {:.1} s",
        a.dir.display(),
        r.stages.len(),
        count(&|v| *v == StageVerdict::Verified),
        count(&|v| *v == StageVerdict::RecomputedIdentical),
        count(&|v| matches!(v, StageVerdict::Tampered(_))),
        count(&|v| matches!(v, StageVerdict::StaleCode { .. })),
        r.top.len() + usize::from(!r.results.ok()),
        t0.elapsed().as_secs_f64()
    );
    Ok(if r.ok() { 0 } else { 1 })
}
