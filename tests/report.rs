//! `repro report RUN_DIR`: the run's HTML page holds its claims, tables,
//! figures and every stage's key and hashes; markup from a spec stays text;
//! an altered file makes the page say so and the command exit 1; a file of
//! the user's at the page's path is never replaced.

mod common;

use common::runs::{modified_spec, read, remove, repro, run_spec, spec_path, text, tmp};
use std::path::Path;

fn report(run: &Path, out: &Path) -> std::process::Output {
    repro(&["report", run.to_str().unwrap(), "-o", out.to_str().unwrap()])
}

/// The base64 payload of every figure's data: URI on the page, decoded.
fn figures(page: &str) -> Vec<Vec<u8>> {
    use base64::Engine;
    page.split("src=\"data:image/svg+xml;base64,")
        .skip(1)
        .map(|s| base64::engine::general_purpose::STANDARD.decode(&s[..s.find('"').unwrap()]).unwrap())
        .collect()
}

#[test]
fn the_page_holds_claims_tables_figures_and_every_stage_and_markup_stays_text() {
    let dir = tmp("report-page");
    let spec = modified_spec(&dir, "fig5", "title: \"reward drop", "title: \"<script>alert(1)</script> reward drop");
    let run = dir.join("fig5");
    run_spec(&spec, &run, 2, &[]);
    let out = dir.join("page.html");
    let o = report(&run, &out);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let page = read(&out);

    assert!(page.starts_with("<!DOCTYPE html>\n<!-- written by repro report -->"), "{}", &page[..80]);
    assert!(!page.to_lowercase().contains("<script"), "the spec's markup reached the page as markup");
    assert!(page.contains("&#60;script&#62;alert(1)&#60;/script&#62; reward drop"), "the title is on the page as text");
    let stages = read(&run.join("manifest.ron")).matches("StageRecord(").count();
    assert!(page.contains(&format!("passed: {stages} stages: {stages} verified")), "the audit's verdict");

    // The claims this run tests (the paper's two, and the defence against
    // each of its two controls), with their families' tables.
    let claims = &page[page.find("<table id=\"claims-table\">").expect("a claims table")..];
    let claims = &claims[..claims.find("</table>").unwrap()];
    assert_eq!(claims.matches("<tr>").count(), 5, "a header and four claims: {claims}");
    assert!(page.contains("comparisons</summary>") && page.contains("<th>p (Holm)</th>"));
    // The figure is the render stage's recorded SVG, byte for byte.
    let svg = std::fs::read(run.join("stages/render-fig5/fig5.svg")).unwrap();
    assert_eq!(figures(&page), vec![svg]);
    // Fig. 5's own table, with its intervals.
    assert!(page.contains("reward drop"), "Fig. 5's table");
    // Every stage with its key and every output's sha256.
    let manifest = read(&run.join("manifest.ron"));
    for line in manifest.lines().map(str::trim) {
        for field in ["name: \"", "key: \"", "sha256: \""] {
            if let Some(v) = line.strip_prefix(field) {
                let v = v.trim_end_matches(['"', ',']);
                assert!(page.contains(v), "{field}{v} is not on the page");
            }
        }
    }
    assert!(page.contains("<th>cpu</th>"), "the platform record");
    remove([dir]);
}

#[test]
fn an_altered_output_is_named_on_the_page_and_exits_1() {
    let dir = tmp("report-altered");
    let run = dir.join("table2");
    run_spec(&spec_path("table2"), &run, 2, &[]);
    // Trailing white space: still a summary that parses, but not the recorded bytes.
    let summary = run.join("stages/eval-flat-original-fgsm-0.125/summary.ron");
    let mut t = read(&summary);
    t.push('\n');
    std::fs::write(&summary, t).unwrap();
    let out = dir.join("page.html");
    let o = report(&run, &out);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let page = read(&out);
    assert!(page.contains("failed: 40 stages"), "the audit's verdict");
    let row = &page[page.find("<td>eval-flat-original-fgsm-0.125</td>").expect("the stage's row")..];
    let row = &row[..row.find("</tr>").unwrap()];
    assert!(row.contains("tampered: stages/eval-flat-original-fgsm-0.125/summary.ron: altered"), "{row}");
    remove([dir]);
}

#[test]
fn a_file_of_the_users_at_the_pages_path_is_kept() {
    let dir = tmp("report-keep");
    let run = dir.join("smoke");
    run_spec(&spec_path("smoke"), &run, 2, &[]);

    // Without --out: RUN_DIR.html beside the folder, never inside it.
    let o = repro(&["report", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let beside = dir.join("smoke.html");
    assert!(read(&beside).starts_with("<!DOCTYPE html>"));
    // A page of its own is replaced.
    let o = repro(&["report", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));

    let mine = dir.join("notes.html");
    std::fs::write(&mine, "<p>my notes</p>").unwrap();
    let o = report(&run, &mine);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("notes.html: exists and is not a page repro report wrote"), "{}", text(&o));
    assert_eq!(read(&mine), "<p>my notes</p>");

    // A FIFO there: an error at once, not a read that waits for a writer.
    let fifo = dir.join("fifo.html");
    assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let o = report(&run, &fifo);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("fifo.html"), "{}", text(&o));
    remove([dir]);
}

/// A run of two training chains: the page names each claim's chain, the
/// pooled ones as pooled (not as chain 0), and gives the run's whole wall
/// time from its journal, every invocation's row summed, beside the plan's
/// estimate; a journal row it cannot read is named on the page by its line.
#[test]
fn the_page_names_each_claims_chains_and_sums_the_journal() {
    let dir = tmp("report-chains");
    let at = "max_steps: Some(40), episodes: Some(2), rollout_episodes: Some(1),";
    let seeded = format!("{at} terrains: Some([flat]), seeds: Some([(terrain: flat, chains: 2, victims: 2)]),");
    let spec = modified_spec(&dir, "fig5", at, &seeded);
    let run = dir.join("fig5");
    run_spec(&spec, &run, 2, &[]);
    // An earlier invocation on another machine, stopped by a signal.
    let journal = run.join("journal.csv");
    let mut rows = read(&journal);
    rows.push_str("2026-12-20 08:00:00 UTC,2026-12-20 09:00:00 UTC,3600,elsewhere,77,SIGTERM\n");
    std::fs::write(&journal, &rows).unwrap();
    let seconds: u64 = rows.lines().skip(1).map(|l| l.split(',').nth(2).unwrap().parse::<u64>().unwrap()).sum();

    let out = dir.join("page.html");
    let o = report(&run, &out);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let page = read(&out);
    let claims = &page[page.find("<table id=\"claims-table\">").expect("a claims table")..];
    let claims = &claims[..claims.find("</table>").unwrap()];
    let results = read(&run.join("results.ron"));
    let pooled = results.matches("pooled: 2,").count();
    assert!(pooled > 0, "the run has pooled claims");
    assert_eq!(claims.matches("<td>0-1 pooled</td>").count(), pooled, "{claims}");
    assert_eq!(claims.matches("<td>1</td>").count(), pooled, "chain 1's claims: {claims}");
    assert_eq!(claims.matches("<td>0</td>").count(), pooled, "chain 0's claims: {claims}");
    assert!(page.contains(&format!("({seconds} s) over 2 invocations of repro run on ")), "the journal's sum");
    assert!(page.contains(", elsewhere, from "), "the other machine");
    assert!(page.contains("repro run --plan&#39;s estimate") || page.contains("repro run --plan's estimate"), "the estimate");

    std::fs::write(&journal, format!("{rows}half a row\n")).unwrap();
    let out = dir.join("again.html");
    let o = report(&run, &out);
    assert_eq!(o.status.code(), Some(0), "the journal is in no hash: {}", text(&o));
    assert!(read(&out).contains("journal.csv: line 4: 1 fields, where a row has 6"), "the bad row named by its line");
    remove([dir]);
}
