//! Docs that cannot go stale: every `oislam` and `oislam-hil` command in the `sh` blocks of
//! README.md and docs/guide.md names a subcommand and flags that exist (`--help` of that
//! subcommand lists each flag), every repository path it names exists, and the commands over
//! the simulated mission run and succeed, on a short mission (the trajectory shortened to one
//! channel of the same harbour) in a scratch directory.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

const DOCS: [&str; 2] = ["README.md", "docs/guide.md"];

/// Commands these docs show that need a vehicle, a network peer or a file of the reader's own:
/// checked for their subcommand, flags and paths, not run.
const NOT_RUN: [&str; 5] = ["run", "demo", "import", "serve", "playback"];

struct Shown {
    doc: &'static str,
    line: String,
    words: Vec<String>,
}

/// The command lines of the `sh` blocks: continuations joined, comments and a trailing `&` cut.
fn shown_commands() -> Vec<Shown> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut shown = Vec::new();
    for doc in DOCS {
        let text = std::fs::read_to_string(root.join(doc)).unwrap();
        let (mut in_sh, mut pending) = (false, String::new());
        for line in text.lines() {
            if line.trim_start().starts_with("```") {
                in_sh = line.trim() == "```sh";
                continue;
            }
            if !in_sh {
                continue;
            }
            let code = line.split(" #").next().unwrap_or("").trim_end();
            if let Some(head) = code.strip_suffix('\\') {
                pending.push_str(head);
                continue;
            }
            let full = std::mem::take(&mut pending) + code;
            let full = full.trim().trim_end_matches('&').trim().to_string();
            let words: Vec<String> = full.split_whitespace().map(str::to_string).collect();
            if matches!(words.first().map(String::as_str), Some("oislam" | "oislam-hil")) {
                shown.push(Shown { doc, line: full, words });
            }
        }
    }
    shown
}

fn binary(name: &str) -> PathBuf {
    let oislam = PathBuf::from(env!("CARGO_BIN_EXE_oislam"));
    if name == "oislam" { oislam } else { oislam.with_file_name(name) }
}

/// The leading words that are not flags: the subcommand and its positional arguments.
fn positionals(words: &[String]) -> Vec<&str> {
    words[1..].iter().map(String::as_str).take_while(|w| !w.starts_with('-')).collect()
}

const REPO_DIRS: [&str; 9] =
    ["firmware-params/", "docs/", "hil/", "models/", "benches/", "tests/", "blueos/", "web/", ".ci/"];

#[test]
fn every_command_in_the_readme_and_the_guide_exists_with_its_flags_and_paths() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let shown = shown_commands();
    assert!(shown.len() >= 10, "{} commands found in {DOCS:?}", shown.len());
    for s in &shown {
        let bin = binary(&s.words[0]);
        if !bin.exists() {
            eprintln!("SKIPPED {}: {} not built (cargo test --workspace)", s.line, bin.display());
            continue;
        }
        let help = Command::new(&bin).args(positionals(&s.words)).arg("--help").output().unwrap();
        let text = String::from_utf8_lossy(&help.stdout);
        assert!(
            help.status.success(),
            "{}: `{}` is not a command: {}",
            s.doc,
            s.line,
            String::from_utf8_lossy(&help.stderr)
        );
        for flag in s.words.iter().filter(|w| w.starts_with("--")) {
            let flag = flag.split('=').next().unwrap();
            assert!(
                text.contains(&format!("{flag} ")) || text.contains(&format!("{flag}\n")),
                "{}: `{}`: no {flag} in:\n{text}",
                s.doc,
                s.line
            );
        }
        for path in s.words.iter().filter(|w| REPO_DIRS.iter().any(|d| w.starts_with(d))) {
            assert!(root.join(path).exists(), "{}: `{}` names {path}, which does not exist", s.doc, s.line);
        }
    }
}

/// `--trajectory NAME` of a shown `oislam sim` becomes the short channel trajectory's file;
/// repository paths are made absolute.
fn for_scratch(words: &[String], short: &Path) -> Vec<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    let mut it = words[1..].iter();
    while let Some(w) = it.next() {
        if w == "--trajectory" && words[1] == "sim" {
            it.next();
            out.extend(["--trajectory".to_string(), short.display().to_string()]);
        } else if REPO_DIRS.iter().any(|d| w.starts_with(d)) {
            out.push(root.join(w).display().to_string());
        } else {
            out.push(w.clone());
        }
    }
    out
}

#[test]
fn the_commands_shown_over_the_simulated_mission_run() {
    let dir = common::scratch_dir("docs-commands");
    let short = dir.join("channel.toml");
    std::fs::write(&short, toml::to_string(&common::channel_trajectory()).unwrap()).unwrap();
    let mut ran = 0;
    // In the order shown: the simulation comes first and the others read what it wrote.
    for s in shown_commands().iter().filter(|s| s.words[0] == "oislam") {
        let sub = s.words[1].as_str();
        let args = for_scratch(&s.words, &short);
        // What the command reads from an earlier one's output, or the reader's own files.
        let inputs_exist = args.iter().skip(1).filter(|a| !a.starts_with('-')).all(|a| {
            let looks_like_file = a.contains('/') || a.contains('.');
            !looks_like_file || dir.join(a).exists() || Path::new(a).is_absolute() || is_output(&args, a)
        });
        // A page served (`--http`) stays up until Ctrl-C.
        let serves = args.iter().any(|a| a == "--http");
        if NOT_RUN.contains(&sub) || serves || !inputs_exist {
            continue;
        }
        let out = Command::new(binary("oislam")).current_dir(&dir).args(&args).output().unwrap();
        assert!(
            out.status.success(),
            "{}: `{}` failed: {}{}",
            s.doc,
            s.line,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        ran += 1;
    }
    eprintln!("{ran} commands ran");
    assert!(ran >= 6, "only {ran} of the shown commands ran");
    std::fs::remove_dir_all(&dir).ok();
}

/// Whether `a` is the value of an `--out` (written, not read).
fn is_output(args: &[String], a: &str) -> bool {
    args.windows(2).any(|w| w[0] == "--out" && w[1] == a)
}
