//! What a user sees, through the real binary: progress when stderr is a pipe, `-q` and `-v`,
//! one numbering of passages, build identity, help, completions, exit codes, paths.

mod common;

use std::process::Output;

use common::{root, softcut};
use serde_json::Value;

/// `softcut [pre...] dry-run tasks/foam-block.yaml --out <tmp> --seed 1 --fault stop@16s [extra...]`
/// with stderr a pipe (never a terminal under the test harness); the environment given. Passage 0
/// of the paper's plan ends at about 14 s, so the stop withdraws in passage 1.
fn short_run(name: &str, pre: &[&str], env: &[(&str, &str)]) -> (Output, Value) {
    let dir = std::env::temp_dir().join(format!("softcut-ux-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut cmd = softcut();
    cmd.args(pre)
        .arg("dry-run")
        .arg(root().join("tasks/foam-block.yaml"))
        .arg("--out")
        .arg(&dir)
        .args(["--seed", "1", "--fault", "stop@16s"])
        .env_remove("SOFTCUT_TRACE")
        .env_remove("SOFTCUT_HEARTBEAT_S");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("softcut runs");
    let summary = std::fs::read_to_string(dir.join("summary.json"))
        .map(|t| serde_json::from_str(&t).expect("summary.json is JSON"))
        .unwrap_or_else(|e| {
            panic!(
                "{name}: no summary.json ({e}); stderr: {}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    let _ = std::fs::remove_dir_all(&dir);
    (out, summary)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn piped_run_prints_a_line_per_passage_and_a_heartbeat() {
    // Heartbeat 0: one on every update (the first comes on the first tick), so the test does not
    // depend on how fast the machine is.
    let (out, summary) = short_run("piped", &[], &[("SOFTCUT_HEARTBEAT_S", "0")]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let err = stderr(&out);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(
        lines.first().copied(),
        Some("passage 0 of 0-39 started at depth 100.0 mm (sim 0.0 s)"),
        "{err}"
    );
    assert!(
        lines.iter().any(|l| l.starts_with("still running... [")
            && l.contains(" s elapsed] passage 0: ")
            && l.contains(" of 203 mm along the curve")),
        "{err}"
    );
    // The end-of-passage line says what summary.json says about that passage.
    let p0 = &summary["per_passage"][0];
    assert_eq!(p0["index"], 0);
    let want = format!(
        "passage 0 ended: reached {:.1} of 202.7 mm, peak resistive force {:.2} N: {}",
        p0["reached_s_m"].as_f64().unwrap() * 1e3,
        p0["peak_force_n"].as_f64().unwrap(),
        p0["end"].as_str().unwrap()
    );
    assert!(lines.contains(&want.as_str()), "{want:?} not in:\n{err}");
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("passage 1 of 0-39 started at depth 100.0 mm (sim ")),
        "{err}"
    );
    // Not verbose: no event dumps, no transitions.
    assert!(!err.contains("Phase {"), "{err}");
    assert!(!err.contains("tare -> descend"), "{err}");
}

#[test]
fn quiet_prints_nothing_on_stderr_and_the_result_on_stdout() {
    let (out, summary) = short_run("quiet", &["-q"], &[("SOFTCUT_HEARTBEAT_S", "0")]);
    assert_eq!(out.status.code(), Some(3));
    assert_eq!(stderr(&out), "");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("passages          2"), "{text}");
    assert_eq!(summary["passages"], 2);
}

#[test]
fn verbose_and_its_old_spelling_print_readable_events() {
    for (name, pre, env) in [
        ("verbose", &["-v"][..], &[][..]),
        ("trace", &[][..], &[("SOFTCUT_TRACE", "1")][..]),
    ] {
        let (out, _) = short_run(name, pre, env);
        let err = stderr(&out);
        // Tare -> descend of passage 0 (after the tare above the curve start), with the time and
        // the reason, no Debug dump.
        let line = err
            .lines()
            .find(|l| l.contains("passage 0: tare -> descend: tared over "))
            .unwrap_or_else(|| panic!("{name}: no transition line in:\n{err}"));
        let t: f64 = line
            .split(" s ")
            .next()
            .and_then(|t| t.trim().parse().ok())
            .unwrap_or_else(|| panic!("{name}: {line:?} does not start with the time"));
        assert!((0.0..14.0).contains(&t), "{name}: {line}");
        assert!(
            err.lines().any(|l| l.contains("passage 0: ")
                && l.contains(" -> retract: tool point rose out of the material")),
            "{name}: {err}"
        );
        assert!(!err.contains("Phase {"), "{name}: {err}");
    }
}

#[test]
fn one_numbering_of_passages_in_lines_reasons_summary_and_recording() {
    let dir = std::env::temp_dir().join(format!("softcut-ux-{}-numbering", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = softcut()
        .args(["-v", "dry-run"])
        .arg(root().join("tasks/foam-block.yaml"))
        .arg("--out")
        .arg(&dir)
        .args(["--seed", "1", "--fault", "stop@16s"])
        .output()
        .expect("softcut runs");
    let err = stderr(&out);
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    // Two passages: index 0 (cut, then retracted) and 1 (stopped on its way back to the start).
    let idx: Vec<u64> = summary["per_passage"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["index"].as_u64().unwrap())
        .collect();
    assert_eq!(idx, [0, 1]);
    // The controller's reason names the passage it starts by the same number.
    assert!(
        err.contains("passage 1: retract -> return: return to the start for passage 1"),
        "{err}"
    );
    // The recording's events and terms count the same way.
    let events = common::topic_messages(&dir.join("run.mcap"), "/events");
    let text: Vec<String> = events.iter().map(|(_, v)| v.to_string()).collect();
    assert!(
        text.iter()
            .any(|t| t.contains("return to the start for passage 1")),
        "{text:?}"
    );
    assert!(!text.iter().any(|t| t.contains("passage 2")), "{text:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `git` in the project, for the build identity's independent truth (None without git).
fn git(args: &[&str]) -> Option<String> {
    let out = std::process::Command::new("git")
        .args(args)
        .current_dir(root())
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// The commit and dirty flag git reports now for the files that go into the binary (the test
/// binary was built from this tree; build.rs asks the same question of the same files).
fn git_identity() -> (String, String) {
    match git(&["rev-parse", "HEAD"]) {
        Some(head) => {
            let dirty = git(&[
                "--no-optional-locks",
                "status",
                "--porcelain",
                "--untracked-files=normal",
                "--",
                "src",
                "tasks",
                "Cargo.toml",
                "Cargo.lock",
                "build.rs",
            ])
            .map(|s| if s.is_empty() { "false" } else { "true" })
            .unwrap_or("unknown");
            (head, dirty.to_string())
        }
        None => ("unknown".into(), "unknown".into()),
    }
}

#[test]
fn version_names_the_commit_the_dirty_flag_and_the_profile() {
    let out = softcut().arg("--version").output().unwrap();
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8_lossy(&out.stdout);
    let (head, dirty) = git_identity();
    assert!(head.len() == 40 || head == "unknown", "{head}");
    // The tests run the release build (`cargo test --release`); a debug build says so.
    let profile = if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    };
    assert_eq!(
        text.trim_end(),
        format!(
            "softcut {} (commit {head}, dirty: {dirty}, {profile} build)",
            env!("CARGO_PKG_VERSION")
        )
    );
}

#[test]
fn the_recording_names_the_binary_that_wrote_it() {
    let dir = std::env::temp_dir().join(format!("softcut-ux-{}-identity", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = softcut()
        .args(["-q", "dry-run"])
        .arg(root().join("tasks/foam-block.yaml"))
        .arg("--out")
        .arg(&dir)
        .args(["--fault", "stop@0.5s"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let bytes = std::fs::read(dir.join("run.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let run = summary
        .metadata_indexes
        .iter()
        .map(|i| mcap::read::metadata(&bytes, i).unwrap())
        .find(|m| m.name == "softcut.run")
        .expect("softcut.run metadata");
    let (head, dirty) = git_identity();
    assert_eq!(run.metadata["git_commit"], head);
    assert_eq!(run.metadata["git_dirty"], dirty);
    assert_eq!(
        run.metadata["build_profile"],
        if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        }
    );
    assert_eq!(run.metadata["softcut_version"], env!("CARGO_PKG_VERSION"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The subcommands `softcut --help` lists (the independent list the help and completions are
/// checked against).
fn subcommands() -> Vec<String> {
    let out = softcut().arg("--help").output().unwrap();
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let list = text
        .split("Commands:\n")
        .nth(1)
        .and_then(|t| t.split("\n\n").next())
        .unwrap_or_else(|| panic!("no command list in:\n{text}"));
    list.lines()
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(str::to_string)
        .collect()
}

#[test]
fn every_subcommand_help_teaches_examples_exit_codes_environment_and_formats() {
    let cmds = subcommands();
    for c in [
        "validate",
        "schema",
        "plan",
        "dry-run",
        "report",
        "bench",
        "completions",
        "man",
    ] {
        assert!(cmds.iter().any(|x| x == c), "{c} not in {cmds:?}");
    }
    for c in &cmds {
        let out = softcut().args([c.as_str(), "--help"]).output().unwrap();
        assert_eq!(out.status.code(), Some(0), "{c}");
        let text = String::from_utf8_lossy(&out.stdout);
        let examples = text
            .split("Examples:\n")
            .nth(1)
            .unwrap_or_else(|| panic!("{c}: no examples in:\n{text}"));
        // Every example runs this subcommand.
        assert!(
            examples.contains(&format!("softcut {c}"))
                || examples.contains(&format!("softcut -q {c}")),
            "{c}: {examples}"
        );
        for code in 0..=5 {
            assert!(
                text.contains(&format!("\n  {code}  ")),
                "{c}: exit code {code} missing in:\n{text}"
            );
        }
        for var in ["SOFTCUT_PROJECT", "SOFTCUT_HEARTBEAT_S", "SOFTCUT_TRACE"] {
            assert!(text.contains(var), "{c}: {var} missing");
        }
        // `--format` is described where it exists (not just listed with its values).
        if let Some(line) = text
            .lines()
            .position(|l| l.trim_start().starts_with("--format"))
        {
            let rest: String = text
                .lines()
                .skip(line)
                .take(4)
                .collect::<Vec<_>>()
                .join(" ");
            assert!(rest.contains("stdout"), "{c}: --format undescribed: {rest}");
        }
    }
}

#[test]
fn completions_and_the_man_page_cover_every_subcommand() {
    let cmds = subcommands();
    for (shell, head) in [
        ("bash", "_softcut()"),
        ("zsh", "#compdef softcut"),
        ("fish", "complete -c softcut"),
    ] {
        let out = softcut().args(["completions", shell]).output().unwrap();
        assert_eq!(out.status.code(), Some(0), "{shell}");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains(head), "{shell}: {head} missing");
        for c in &cmds {
            assert!(text.contains(c.as_str()), "{shell}: {c} missing");
        }
        assert!(
            text.contains("no-vision"),
            "{shell}: dry-run's flags missing"
        );
    }
    let out = softcut().args(["completions", "tcsh"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));

    let out = softcut().arg("man").output().unwrap();
    assert_eq!(out.status.code(), Some(0));
    let page = String::from_utf8_lossy(&out.stdout);
    assert!(
        page.starts_with(".ie") || page.contains(".TH softcut 1"),
        "{page}"
    );
    assert!(
        page.contains(".SH SUBCOMMANDS") || page.contains("SUBCOMMANDS"),
        "{page}"
    );
    for c in &cmds {
        assert!(
            page.contains(&format!("softcut\\-{}", c.replace('-', "\\-"))),
            "man: {c}"
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let out = softcut()
        .args(["man", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    for c in &cmds {
        let p = dir.path().join(format!("softcut-{c}.1"));
        let page = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(page.contains("Examples:"), "{c}");
    }
}

/// A copy of the plan with `force.k_z` twice (the second at line `line`).
fn plan_with_duplicate_k_z(dir: &std::path::Path) -> (std::path::PathBuf, usize) {
    let text = std::fs::read_to_string(root().join("tasks/foam-block.yaml")).unwrap();
    let text = text.replace(
        "../calibrations",
        &root().join("calibrations").display().to_string(),
    );
    let line = text
        .lines()
        .position(|l| l.starts_with("force:"))
        .expect("force line");
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[line] = "force:\n  k_z: \"6 (mm/s)/N\"\n  filter_cutoff: \"10 Hz\"\n  k_z: 7\n  max_slice_speed: \"20 mm/s\"".into();
    let p = dir.join("dup.yaml");
    std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    // 0-based `line` is the `force:` line: the second k_z is three lines below, 1-based.
    (p, line + 4)
}

#[test]
fn a_duplicate_key_names_its_field_path_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let (plan, line) = plan_with_duplicate_k_z(dir.path());
    let out = softcut()
        .args(["validate", "--format", "json"])
        .arg(&plan)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let d = &v["diagnostics"][0];
    assert_eq!(d["path"], "force.k_z", "{v}");
    assert_eq!(d["line"], line as u64, "{v}");
    assert_eq!(d["column"], 3, "{v}");
    // Text: on stderr, with its `= field:` line like every other diagnostic; plan and dry-run
    // say the same on stderr and print no result.
    for cmd in ["validate", "plan", "dry-run"] {
        let out = softcut().arg(cmd).arg(&plan).output().unwrap();
        assert_eq!(out.status.code(), Some(1), "{cmd}");
        let err = stderr(&out);
        assert!(
            err.contains(&format!(
                "{}:{line}:3: error: duplicate key `k_z`\n  = field: force.k_z\n",
                plan.display()
            )),
            "{cmd}: {err}"
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        if cmd == "validate" {
            assert_eq!(
                stdout,
                format!("{}: invalid (1 error(s), 0 warning(s))\n", plan.display())
            );
        } else {
            assert_eq!(stdout, "", "{cmd}");
        }
    }
}

#[test]
fn validate_reads_a_plan_from_stdin() {
    use std::io::Write;
    let run = |bytes: &[u8], extra: &[&str]| {
        let mut child = softcut()
            .arg("validate")
            .args(extra)
            .arg("-")
            // Its calibration paths (`../calibrations/...`) are relative to the working directory.
            .current_dir(root().join("tasks"))
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        child.stdin.take().unwrap().write_all(bytes).unwrap();
        child.wait_with_output().unwrap()
    };
    let plan = std::fs::read(root().join("tasks/foam-block.yaml")).unwrap();
    let out = run(&plan, &[]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(String::from_utf8_lossy(&out.stdout), "<stdin>: ok\n");
    // An invalid one: located diagnostics naming <stdin>, the same as for the file.
    let bad = String::from_utf8_lossy(&plan).replace("feed: \"10 mm/s\"", "feed: \"10 deg\"");
    assert_ne!(bad.as_bytes(), &plan[..], "the plan's feed line changed");
    let out = run(bad.as_bytes(), &["--format", "json"]);
    assert_eq!(out.status.code(), Some(1));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["diagnostics"][0]["file"], "<stdin>", "{v}");
    assert_eq!(v["diagnostics"][0]["path"], "passages.feed", "{v}");
    let feed_line = bad
        .lines()
        .position(|l| l.contains("feed: \"10 deg\""))
        .unwrap()
        + 1;
    assert_eq!(v["diagnostics"][0]["line"], feed_line as u64, "{v}");
    // `-` twice is a usage error.
    let out = softcut().args(["validate", "-", "-"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_default_run_directory_is_in_the_plans_project_not_the_working_directory() {
    // A project of its own (tasks/ and calibrations/), run from another directory.
    let project = tempfile::tempdir().unwrap();
    let elsewhere = tempfile::tempdir().unwrap();
    for d in ["tasks", "calibrations"] {
        std::fs::create_dir_all(project.path().join(d)).unwrap();
    }
    std::fs::copy(
        root().join("tasks/foam-block.yaml"),
        project.path().join("tasks/foam-block.yaml"),
    )
    .unwrap();
    for e in std::fs::read_dir(root().join("calibrations")).unwrap() {
        let e = e.unwrap();
        // calibrations/krl/ holds the KRL programs: not read by a dry run.
        if !e.path().is_file() {
            continue;
        }
        std::fs::copy(
            e.path(),
            project.path().join("calibrations").join(e.file_name()),
        )
        .unwrap();
    }
    let out = softcut()
        .args(["-q", "dry-run"])
        .arg(project.path().join("tasks/foam-block.yaml"))
        .args(["--fault", "stop@0.5s", "--format", "json"])
        .current_dir(elsewhere.path())
        .env_remove("SOFTCUT_PROJECT")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    let recording = std::path::PathBuf::from(summary["recording"].as_str().unwrap());
    let runs = project.path().join("runs");
    assert!(
        recording.starts_with(&runs),
        "{} not in {}",
        recording.display(),
        runs.display()
    );
    assert!(recording.is_file());
    assert_eq!(
        std::fs::read_dir(elsewhere.path()).unwrap().count(),
        0,
        "nothing in the cwd"
    );
}
