//! The README and the guide (`docs/src/`, an mdBook) hold what they say:
//!
//! * the README has at most 250 lines, and SUMMARY.md lists every page of the guide;
//! * every link between pages resolves, to a file and, with `#anchor`, to a heading;
//! * every shell block either runs in a test or says what it needs (`# needs: …` as
//!   its first line): `<!-- test: docs -->` before a block runs it here, as written, in
//!   a scratch checkout with the built binaries; `<!-- test: FILE -->` names the test or
//!   script that runs it, which must read the page or hold the block's commands;
//! * the README's `rig compare` table is what `rig compare` prints (the rows that do
//!   not depend on the machine), and the exit-status table is the code's.

mod common;

use common::*;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A markdown page of the repository: its path relative to the repository, and text.
struct Page {
    path: PathBuf,
    text: String,
}

fn page(rel: &str) -> Page {
    Page { path: PathBuf::from(rel), text: std::fs::read_to_string(repo().join(rel)).unwrap() }
}

/// The guide's pages (docs/src/*.md), sorted.
fn guide() -> Vec<Page> {
    let mut names: Vec<String> = std::fs::read_dir(repo().join("docs/src"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".md"))
        .collect();
    names.sort();
    names.iter().map(|n| page(&format!("docs/src/{n}"))).collect()
}

/// Every page a reader goes between: the README, the guide, ARCHITECTURE.md, WIRE.md.
fn pages() -> Vec<Page> {
    let mut all = vec![page("README.md"), page("ARCHITECTURE.md"), page("proto/WIRE.md")];
    all.extend(guide());
    all
}

/// A heading's anchor as GitHub and mdBook make it: lower case, letters, digits, `-`
/// and `_` kept, spaces to `-`, everything else dropped.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The lines of `text` outside fenced code blocks, with their numbers (from 1).
fn prose_lines(text: &str) -> Vec<(usize, &str)> {
    let mut fence = false;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fence = !fence;
            continue;
        }
        if !fence {
            out.push((i + 1, line));
        }
    }
    out
}

fn anchors(text: &str) -> BTreeSet<String> {
    prose_lines(text)
        .into_iter()
        .filter_map(|(_, l)| l.strip_prefix('#').map(|h| slug(h.trim_start_matches('#'))))
        .collect()
}

/// The link targets of `text` (`[…](target)` and `![…](target)`), outside code, with
/// their line numbers.
fn links(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (n, line) in prose_lines(text) {
        // Inline code holds no links.
        let prose: String = line.split('`').step_by(2).collect::<Vec<_>>().join(" ");
        let mut rest = prose.as_str();
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(end) = after.find(')') else { break };
            out.push((n, after[..end].trim().to_owned()));
            rest = &after[end..];
        }
    }
    out
}

/// What is wrong with the links between `pages` (files read through `exists` and
/// `text_of`, so a test can give pages of its own): each broken link, named.
fn broken_links(
    pages: &[Page],
    exists: &dyn Fn(&Path) -> bool,
    text_of: &dyn Fn(&Path) -> Option<String>,
) -> Vec<String> {
    let mut broken = Vec::new();
    for p in pages {
        for (line, target) in links(&p.text) {
            if target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            let (file, anchor) = match target.split_once('#') {
                Some((f, a)) => (f, Some(a)),
                None => (target.as_str(), None),
            };
            let resolved =
                if file.is_empty() { p.path.clone() } else { normalise(&p.path.parent().unwrap().join(file)) };
            let at = format!("{}:{line}: ({target})", p.path.display());
            if !exists(&resolved) {
                broken.push(format!("{at}: no file {}", resolved.display()));
                continue;
            }
            if let Some(anchor) = anchor {
                match text_of(&resolved) {
                    Some(text) if anchors(&text).contains(anchor) => {}
                    Some(_) => broken.push(format!("{at}: {} has no heading #{anchor}", resolved.display())),
                    None => broken.push(format!("{at}: #{anchor} on a file that is no page")),
                }
            }
        }
    }
    broken
}

/// `a/b/../c` as `a/c` (the path need not exist).
fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            std::path::Component::ParentDir => {
                out.pop();
            }
            std::path::Component::CurDir => {}
            c => out.push(c),
        }
    }
    out
}

fn repo_exists(p: &Path) -> bool {
    repo().join(p).exists()
}

fn repo_page(p: &Path) -> Option<String> {
    (p.extension().is_some_and(|e| e == "md")).then(|| std::fs::read_to_string(repo().join(p)).ok()).flatten()
}

#[test]
fn the_readme_is_short_and_the_summary_lists_every_page() {
    let readme = page("README.md");
    let lines = readme.text.lines().count();
    assert!(lines <= 250, "README.md has {lines} lines; the guide (docs/src) holds the rest");
    let summary = page("docs/src/SUMMARY.md");
    let listed: BTreeSet<String> = links(&summary.text).into_iter().map(|(_, t)| t).collect();
    for p in guide() {
        let name = p.path.file_name().unwrap().to_string_lossy().into_owned();
        if name != "SUMMARY.md" {
            assert!(listed.contains(&name), "docs/src/SUMMARY.md does not list {name}");
        }
    }
    assert!(repo().join("docs/book.toml").is_file());
}

#[test]
fn every_link_between_pages_resolves_to_a_file_and_a_heading() {
    let all = pages();
    assert!(all.iter().map(|p| links(&p.text).len()).sum::<usize>() > 50, "the pages link to each other");
    let broken = broken_links(&all, &repo_exists, &repo_page);
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn the_link_check_finds_a_missing_page_and_a_missing_heading() {
    let pages = [Page {
        path: "docs/src/a.md".into(),
        text:
            "# A\n\n## Two words\n\n[ok](#two-words) [b](b.md#there) [gone](c.md) [no](b.md#nowhere) `[code](x.md)`\n\
               ```\n[in a block](y.md)\n```\n"
                .into(),
    }];
    let exists = |p: &Path| p == Path::new("docs/src/a.md") || p == Path::new("docs/src/b.md");
    let text_of = |p: &Path| match p.to_str() {
        Some("docs/src/b.md") => Some("# B\n\n## There\n".to_owned()),
        Some("docs/src/a.md") => Some(pages[0].text.clone()),
        _ => None,
    };
    let broken = broken_links(&pages, &exists, &text_of);
    assert_eq!(broken.len(), 2, "{broken:?}");
    assert!(broken[0].contains("no file docs/src/c.md") && broken[1].contains("no heading #nowhere"), "{broken:?}");
    assert_eq!(slug("What `rig compare` prints"), "what-rig-compare-prints");
    assert_eq!(slug("Lockstep through the CAN path"), "lockstep-through-the-can-path");
}

/// A fenced block of a page.
#[derive(Debug)]
struct Block {
    page: PathBuf,
    line: usize,
    lang: String,
    /// `X` of a `<!-- test: X -->` on the line before the fence.
    test: Option<String>,
    /// The block's lines, the fence's indentation removed.
    body: Vec<String>,
}

fn blocks(p: &Page) -> Vec<Block> {
    let lines: Vec<&str> = p.text.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let l = lines[i];
        let Some(lang) = l.trim_start().strip_prefix("```") else {
            i += 1;
            continue;
        };
        let indent = l.len() - l.trim_start().len();
        let test = i
            .checked_sub(1)
            .and_then(|j| lines[j].trim().strip_prefix("<!-- test: "))
            .and_then(|m| m.strip_suffix(" -->"))
            .map(str::to_owned);
        let mut body = Vec::new();
        i += 1;
        while i < lines.len() && !lines[i].trim_start().starts_with("```") {
            body.push(lines[i].get(indent..).unwrap_or("").to_owned());
            i += 1;
        }
        out.push(Block {
            page: p.path.clone(),
            line: i + 1 - body.len() - 1,
            lang: lang.trim().to_owned(),
            test,
            body,
        });
        i += 1;
    }
    out
}

/// The commands of a block: `\`-continued lines joined, comments and blank lines
/// left out.
fn commands(b: &Block) -> Vec<String> {
    let mut out = Vec::new();
    let mut current = String::new();
    for l in &b.body {
        let l = match l.find(" #") {
            Some(i) => &l[..i],
            None => l.as_str(),
        };
        let l = l.trim();
        if l.starts_with('#') || (l.is_empty() && current.is_empty()) {
            continue;
        }
        match l.strip_suffix('\\') {
            Some(head) => current += &format!("{} ", head.trim()),
            None => {
                current += l;
                out.push(std::mem::take(&mut current));
            }
        }
    }
    out
}

fn is_shell(b: &Block) -> bool {
    ["sh", "bash", "shell", "console"].contains(&b.lang.as_str())
}

fn needs(b: &Block) -> Option<&str> {
    b.body.first().and_then(|l| l.trim().strip_prefix("# needs: "))
}

/// A placeholder of a usage line (`CMD`, `[ARGS]`, `K/N`), not a word to find.
fn placeholder(w: &str) -> bool {
    w.starts_with('[') || (w.len() > 1 && w.chars().all(|c| c.is_ascii_uppercase() || c == '_'))
}

/// Why block `b`, marked `<!-- test: file -->`, is not shown to run in `file`: `file`
/// must read the block's page, or hold each of its commands (verbatim for a script;
/// for a Rust test, every word but the program, as the test spells its arguments).
fn not_in(b: &Block, file: &str) -> Option<String> {
    let Ok(text) = std::fs::read_to_string(repo().join(file)) else {
        return Some(format!("no file {file}"));
    };
    if text.contains(&b.page.display().to_string()) {
        return None;
    }
    for cmd in commands(b) {
        let cmd = cmd.strip_prefix("tests/vcan/run -- ").unwrap_or(&cmd);
        let words: Vec<&str> = cmd.split_whitespace().collect();
        let verbatim = !file.ends_with(".rs") && !words.iter().any(|w| placeholder(w));
        if verbatim {
            if !text.contains(cmd) {
                return Some(format!("{file} does not run `{cmd}`"));
            }
            continue;
        }
        for w in words.iter().skip(if file.ends_with(".rs") { 1 } else { 0 }) {
            if !placeholder(w) && *w != "--" && !text.contains(w) {
                return Some(format!("{file} does not hold `{w}` of `{cmd}`"));
            }
        }
    }
    None
}

#[test]
fn every_shell_block_runs_in_a_test_or_says_what_it_needs() {
    let mut unmarked = Vec::new();
    let mut counts = (0, 0, 0);
    for p in pages() {
        for b in blocks(&p).iter().filter(|b| is_shell(b)) {
            let at = format!("{}:{}", b.page.display(), b.line);
            match (b.test.as_deref(), needs(b)) {
                (Some(_), Some(_)) => unmarked.push(format!("{at}: both a test and `# needs:`")),
                (Some("docs"), None) => counts.0 += 1,
                (Some(file), None) => {
                    counts.1 += 1;
                    if let Some(why) = not_in(b, file) {
                        unmarked.push(format!("{at}: {why}"));
                    }
                }
                (None, Some(_)) => counts.2 += 1,
                (None, None) => unmarked.push(format!("{at}: neither `<!-- test: … -->` before it nor `# needs: …`")),
            }
        }
    }
    assert!(unmarked.is_empty(), "shell blocks:\n{}", unmarked.join("\n"));
    assert!(counts.0 >= 5 && counts.1 >= 5, "blocks run here, run elsewhere, needing hardware: {counts:?}");
}

/// A scratch checkout for the blocks: the repository's directories the commands name,
/// `target/release` the built binaries, and the binaries and the test venv on PATH.
fn checkout(dir: &Path) -> (PathBuf, String) {
    let work = dir.join("checkout");
    std::fs::create_dir_all(work.join("target")).unwrap();
    for d in ["deploy", "python", "tests", "examples", "proto", "docs"] {
        std::os::unix::fs::symlink(repo().join(d), work.join(d)).unwrap();
    }
    let bin = Path::new(env!("CARGO_BIN_EXE_rig")).parent().unwrap();
    std::os::unix::fs::symlink(bin, work.join("target/release")).unwrap();
    let venv_bin = python_with_mcap().parent().unwrap().to_owned();
    let path = format!("{}:{}:{}", bin.display(), venv_bin.display(), std::env::var("PATH").unwrap_or_default());
    (work, path)
}

/// `cargo build` in a block is the build that made this test's binaries: it stands in
/// for that and nothing else.
const CARGO: &str = r#"cargo() {
  case "$1" in
    build) echo "docs test: \`cargo $*\` is the build this test was built by" >&2 ;;
    *) echo "docs test: \`cargo $1\` is not stood in for" >&2; return 1 ;;
  esac
}
"#;

/// Runs a block's lines with bash (`-e`, `pipefail`) in `work`; returns its stdout.
fn run_block(b: &Block, work: &Path, path: &str) -> String {
    let script = format!("set -euo pipefail\n{CARGO}{}\n", b.body.join("\n"));
    let log = work.join(format!("block-{}.err", b.line));
    let mut child = Command::new("bash")
        .arg("-c")
        .arg(&script)
        .current_dir(work)
        .env("PATH", path)
        .env("PIP_DISABLE_PIP_VERSION_CHECK", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stdout, &mut s).unwrap();
        s
    });
    let started = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if started.elapsed() > Duration::from_secs(600) {
            let _ = child.kill();
            panic!("{}:{} ran over 600 s", b.page.display(), b.line);
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = reader.join().unwrap();
    assert!(
        status.success(),
        "{}:{} failed ({status}):\n{script}\nstdout:\n{out}\nstderr:\n{}",
        b.page.display(),
        b.line,
        std::fs::read_to_string(&log).unwrap_or_default()
    );
    out
}

/// The rows of a `rig compare` table that depend on the code alone, not the machine
/// (lockstep), whitespace collapsed.
fn deterministic_rows(table: &str) -> Vec<String> {
    let timed = ["steps per second", "command round trip"];
    table
        .lines()
        .filter(|l| !l.trim().is_empty() && !timed.iter().any(|t| l.starts_with(t)))
        .map(|l| l.split_whitespace().collect::<Vec<_>>().join(" "))
        .collect()
}

#[test]
fn the_blocks_marked_for_it_run_as_written_and_the_readme_shows_what_rig_compare_prints() {
    let dir = scratch("docs-blocks");
    let (work, path) = checkout(&dir);
    let mut ran = 0;
    for p in pages() {
        for b in blocks(&p).iter().filter(|b| b.test.as_deref() == Some("docs")) {
            assert!(is_shell(b), "{}:{}: only shell blocks run", b.page.display(), b.line);
            let out = run_block(b, &work, &path);
            ran += 1;
            if commands(b).iter().any(|c| c.ends_with("rig compare")) {
                // The README's table, the first plain block after the command.
                let shown = blocks(&p)
                    .into_iter()
                    .find(|o| o.line > b.line && o.lang.is_empty())
                    .expect("the README shows what rig compare prints");
                let printed: String = out
                    .lines()
                    .skip_while(|l| !l.starts_with("controller "))
                    .take_while(|l| !l.starts_with("wrote "))
                    .collect::<Vec<_>>()
                    .join("\n");
                assert_eq!(
                    deterministic_rows(&shown.body.join("\n")),
                    deterministic_rows(&printed),
                    "README's rig compare table differs from what it prints:\n{out}"
                );
            }
        }
    }
    assert!(ran >= 5, "{ran} blocks ran");
    // What they made is there: the sweep's merged results, the program's run.
    assert!(work.join("runs/sweep/robustness/results.csv").is_file());
    assert!(work.join("runs/mine/summary.json").is_file() && work.join("runs/pursuit/summary.json").is_file());
    // The README's run through MuJoCo: a trace, an MCAP and a verdict.
    let mujoco = work.join("runs/mujoco");
    for f in ["trace.csv", "run.mcap", "summary.json", "plant.log"] {
        assert!(mujoco.join(f).is_file(), "the README's MuJoCo run wrote no {f}");
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(mujoco.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["verdict"]["outcome"], "diverged", "the README says diverged: {s:#}");
}

#[test]
fn the_exit_status_table_is_the_codes() {
    use rig::run::verdict::{EXIT_DIVERGED, EXIT_INCOMPLETE, EXIT_OFF_TRACK};
    let reference = page("docs/src/reference.md").text;
    let section = reference.split("\n## Exit statuses\n").nth(1).expect("docs/src/reference.md has \"Exit statuses\"");
    let rows: Vec<(String, String)> = section
        .lines()
        .take_while(|l| !l.starts_with("## "))
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            (cells.len() >= 4 && cells[1].chars().next().is_some_and(|c| c.is_ascii_digit()))
                .then(|| (cells[1].to_owned(), cells[2].to_owned()))
        })
        .collect();
    let status = |s: String| rows.iter().find(|r| r.0 == s).map(|r| r.1.clone()).unwrap_or_default();
    for (code, word) in
        [(EXIT_DIVERGED, "`diverged`"), (EXIT_INCOMPLETE, "`incomplete`"), (EXIT_OFF_TRACK, "`off_track`")]
    {
        assert!(status(code.to_string()).contains(word), "exit status {code} is {word}: {rows:?}");
    }
    for s in ["0", "1", "2", "128 + N"] {
        assert!(!status(s.to_owned()).is_empty(), "no row for exit status {s}: {rows:?}");
    }
    // The verdict's list names every outcome with its status.
    let verdict = reference.split("\n## The verdict\n").nth(1).unwrap();
    for (word, code) in
        [("tracked", 0), ("off_track", EXIT_OFF_TRACK), ("diverged", EXIT_DIVERGED), ("incomplete", EXIT_INCOMPLETE)]
    {
        assert!(
            verdict.contains(&format!("`{word}` (exit {code})")),
            "the verdict's list lacks `{word}` (exit {code})"
        );
    }
}
