//! Fuzzing the plan and calibration loaders on the stable toolchain (proptest; no nightly, so no
//! cargo-fuzz).
//!
//! Inputs: arbitrary bytes (raw, and YAML-ish token soup, each under every file kind's modeline),
//! and mutations of the committed valid files (tasks/foam-block.yaml, tasks/wave-slab.yaml,
//! calibrations/*.yaml): bit flips, byte changes, deletions, insertions, duplicated, deleted and
//! swapped lines, truncations, numbers replaced by huge / tiny / NaN / negative / malformed values,
//! units swapped, indentation changed, deep nesting, long lines. Each case is loaded in-process
//! (`plan::validate_paths` and `plan::load` on a temporary copy of the project's layout) on a
//! thread of its own, and asserts:
//! - no panic;
//! - it returns within [`CASE_TIMEOUT`] (a hang guard: a case that does not return writes its bytes
//!   to `$CARGO_TARGET_TMPDIR/loader-fuzz-hang.yaml`, prints them, and ends the test binary, since
//!   a hung thread cannot be stopped);
//! - it never has more than [`MAX_CASE_HEAP`] of heap live above its start (a counting global
//!   allocator, per thread; beyond [`HARD_CAP`] an allocation fails and the binary aborts);
//! - a rejection is at least one error, every diagnostic names the file it is about (the fuzzed
//!   file, or a calibration it references), at a line of that file, with a message; text and JSON
//!   renderings say the same; `plan::load` and `plan::validate_paths` agree exactly;
//! - a calibration's own diagnostics are found again when the plan referencing it is validated;
//! - a mutated plan that validates (and differs from the original) goes through `softcut plan`
//!   with neither panic nor hang ([`BIN_TIMEOUT`], `ulimit -v` [`BIN_ADDRESS_SPACE_KIB`]).
//!
//! A few cases also go through `softcut validate` (exit 0 or 1, the same JSON as in-process, peak
//! resident set within [`BIN_EXTRA_RSS_KIB`] of validating the valid plan), and a fixed set of
//! hostile files (over the size limit, deep nesting, many nodes, devices, directories).
//!
//! In-process cases run on an 8 MiB stack, the binary's main thread's, where `softcut validate`
//! loads.
//!
//! CI runs about 540 cases in all (about 10 s on 2 cores, 30 s when the machine is busy). The long
//! run, e.g. before a release (every property runs that many cases):
//! `PROPTEST_CASES=100000 cargo test --release --locked --test loader_fuzz`
//! The in-process properties take about 20 ms a case (about 35 min each for 100 000 cases); the
//! two that run the binary on every case take 0.1-0.6 s a case, so run them with fewer, e.g.
//! `PROPTEST_CASES=5000 cargo test --release --locked --test loader_fuzz -- binary scaled`.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::FileFailurePersistence;
use serde_json::Value;
use softcut::plan::{self, SchemaKind, ValidationReport};

use common::{softcut_guarded, Guard};

#[global_allocator]
static ALLOC: common::alloc::Counting = common::alloc::Counting;

/// Longest an in-process load of a small file may take (hang guard only)...
const CASE_TIMEOUT: Duration = Duration::from_secs(2);
/// ... and how much longer per MiB of input (the hostile files are up to 1 MiB).
const CASE_TIMEOUT_PER_MIB: Duration = Duration::from_secs(10);
/// Most heap one load may hold live at once.
const MAX_CASE_HEAP: i64 = 64 << 20;
/// Beyond this an allocation on a fuzzing thread fails (and the test binary aborts).
const HARD_CAP: i64 = 512 << 20;
/// Longest `softcut validate` or `softcut plan` may take (hang guard only).
const BIN_TIMEOUT: Duration = Duration::from_secs(20);
/// `ulimit -v` of the binary (KiB): OpenCV and the thread stacks map about 250 MiB to begin with.
const BIN_ADDRESS_SPACE_KIB: u64 = 1 << 20;
/// Most resident memory `softcut validate` may use beyond validating the valid plan (KiB).
const BIN_EXTRA_RSS_KIB: u64 = 64 << 10;

const CALIBRATIONS: [&str; 4] = [
    "calibrations/cell.yaml",
    "calibrations/kuka-lwr4plus.yaml",
    "calibrations/camera.yaml",
    "calibrations/force-sensor.yaml",
];
const PLANS: [&str; 2] = ["tasks/foam-block.yaml", "tasks/wave-slab.yaml"];

/// `cases` unless PROPTEST_CASES says otherwise.
fn config(cases: u32) -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(cases);
    ProptestConfig {
        cases,
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(
            "proptest-regressions/loader_fuzz.txt",
        ))),
        ..ProptestConfig::default()
    }
}

fn guard() -> Guard {
    Guard {
        timeout: BIN_TIMEOUT,
        address_space_kib: Some(BIN_ADDRESS_SPACE_KIB),
    }
}

// ---- the project's layout in a temporary directory

/// tasks/ and calibrations/ copied into a fresh directory, so that a plan's relative calibration
/// paths resolve to copies a case may mutate.
struct Fixture {
    dir: tempfile::TempDir,
}

impl Fixture {
    fn new() -> Fixture {
        let dir = tempfile::Builder::new()
            .prefix("softcut-fuzz-")
            .tempdir()
            .expect("temp dir");
        for sub in ["tasks", "calibrations"] {
            std::fs::create_dir(dir.path().join(sub)).expect("mkdir");
        }
        for f in PLANS.iter().chain(CALIBRATIONS.iter()) {
            std::fs::copy(common::root().join(f), dir.path().join(f)).expect("copy");
        }
        Fixture { dir }
    }
    fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }
    /// The files a diagnostic may name: the fixture's, and /dev/zero, which fuzzed plans
    /// reference (see [`TOKENS`]).
    fn known_files(&self) -> Vec<PathBuf> {
        PLANS
            .iter()
            .chain(CALIBRATIONS.iter())
            .map(|f| self.path(f))
            .chain([PathBuf::from("/dev/zero")])
            .collect()
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    a == b
        || matches!(
            (std::fs::canonicalize(a), std::fs::canonicalize(b)),
            (Ok(x), Ok(y)) if x == y
        )
}

// ---- running one case on a guarded thread

/// The start of an input, for messages (the whole of it is in the failing case).
fn show(bytes: &[u8]) -> String {
    const SHOWN: usize = 1500;
    let head = String::from_utf8_lossy(&bytes[..bytes.len().min(SHOWN)]).into_owned();
    if bytes.len() > SHOWN {
        format!("{head:?}... ({} bytes)", bytes.len())
    } else {
        format!("{head:?}")
    }
}

fn case_timeout(bytes: &[u8]) -> Duration {
    CASE_TIMEOUT + CASE_TIMEOUT_PER_MIB.mul_f64(bytes.len() as f64 / (1 << 20) as f64)
}

/// A case that did not return: keep its bytes, say where, and end the test binary (the hung
/// thread cannot be stopped, and shrinking would pile more of them up).
fn report_hang(what: &str, bytes: &[u8]) -> ! {
    use std::io::Write;
    let keep = Path::new(env!("CARGO_TARGET_TMPDIR")).join("loader-fuzz-hang.yaml");
    let _ = std::fs::write(&keep, bytes);
    // Written straight to stderr: the test harness's capture would be lost with the process.
    let _ = writeln!(
        std::io::stderr(),
        "\nHANG: {what} did not return within {:?}; the input is kept in {}\n\
         bytes: {}\n",
        case_timeout(bytes),
        keep.display(),
        show(bytes)
    );
    std::process::exit(1);
}

/// Run `f` on a thread of its own: its result and the peak heap it held, or why it failed.
fn guarded<T: Send + 'static>(
    what: &str,
    bytes: &[u8],
    f: impl FnOnce() -> T + Send + 'static,
) -> (T, i64) {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name(format!("fuzz-{what}"))
        // The stack of the binary's main thread, where `softcut validate` loads.
        .stack_size(8 << 20)
        .spawn(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                common::alloc::measure(HARD_CAP, f)
            }));
            let _ = tx.send(r.map_err(|p| {
                p.downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a non-string panic".into())
            }));
        })
        .expect("spawn");
    match rx.recv_timeout(case_timeout(bytes)) {
        Ok(Ok((out, peak))) => {
            assert!(
                peak <= MAX_CASE_HEAP,
                "{what}: held {peak} bytes of heap at once (bound {MAX_CASE_HEAP}); input: {}",
                show(bytes)
            );
            (out, peak)
        }
        Ok(Err(msg)) => panic!("{what} PANICKED: {msg}; input: {}", show(bytes)),
        Err(_) => report_hang(what, bytes),
    }
}

/// Line breaks as YAML counts them, and one more (a diagnostic may point just past the end).
fn max_line(bytes: &[u8]) -> usize {
    bytes.iter().filter(|&&b| b == b'\n' || b == b'\r').count() + 2
}

/// What every validation must show: each diagnostic names a file it may be about, at a line of
/// the fuzzed file when it is that one, with a message; an invalid report has an error naming
/// `subject`; the renderings agree.
fn check_report(rep: &ValidationReport, subject: &Path, bytes: &[u8], known: &[PathBuf]) {
    use std::io::Read;
    // The subject as it is on disk (not `bytes` when a calibration was fuzzed), bounded: it may be
    // a device.
    let mut on_disk = Vec::new();
    if let Ok(f) = std::fs::File::open(subject) {
        let _ = f
            .take(plan::yaml::MAX_BYTES as u64 + 1)
            .read_to_end(&mut on_disk);
    }
    let ctx = || format!("{}; input: {}", rep.render_text(), show(bytes));
    for d in &rep.diagnostics {
        assert!(
            same_file(&d.file, subject) || known.iter().any(|k| same_file(&d.file, k)),
            "diagnostic names an unexpected file {}: {}",
            d.file.display(),
            ctx()
        );
        assert!(d.line >= 1 && d.column >= 1, "unlocated: {d}; {}", ctx());
        if d.file == subject {
            assert!(
                d.line <= max_line(&on_disk),
                "line past the end: {d}; {}",
                ctx()
            );
        }
        assert!(!d.message.trim().is_empty(), "empty message: {}", ctx());
        let head = format!(
            "{}:{}:{}: {}: ",
            d.file.display(),
            d.line,
            d.column,
            d.severity.as_str()
        );
        assert!(d.to_string().starts_with(&head), "{d}");
    }
    if !rep.valid() {
        assert!(rep.error_count() >= 1);
        assert!(
            rep.diagnostics
                .iter()
                .any(|d| d.severity == plan::Severity::Error && d.file == subject),
            "a rejection of {} without an error naming it: {}",
            subject.display(),
            ctx()
        );
    }
    let json = rep.to_json();
    assert_eq!(json["valid"], Value::Bool(rep.valid()));
    assert_eq!(json["error_count"], rep.error_count());
    assert_eq!(
        json["diagnostics"].as_array().map(Vec::len),
        Some(rep.diagnostics.len())
    );
    assert!(rep.render_text().matches(": error: ").count() >= rep.error_count());
}

/// Debug text of a loaded plan with the fixture's directory taken out, to tell a mutated plan
/// that loads the same as the original from one that changed.
fn plan_fingerprint(p: &plan::Plan, dir: &Path) -> String {
    format!("{p:?}").replace(&dir.display().to_string(), "<DIR>")
}

/// The fingerprint of each committed plan, loaded from a fixture.
fn original_fingerprint(plan_rel: &str) -> &'static str {
    static CELLS: [OnceLock<String>; 2] = [OnceLock::new(), OnceLock::new()];
    let i = PLANS.iter().position(|p| *p == plan_rel).expect("a plan");
    CELLS[i].get_or_init(|| {
        let fx = Fixture::new();
        let p = plan::load(&fx.path(plan_rel)).expect("the committed plan loads");
        plan_fingerprint(&p, fx.dir.path())
    })
}

/// Load the file at `path` in-process (validate and load) and check the outcome; the plan when
/// it loaded.
fn load_checked(fx: &Fixture, path: &Path, bytes: &[u8]) -> (ValidationReport, Option<plan::Plan>) {
    let p = path.to_path_buf();
    let ((rep, loaded), _) = guarded("plan::validate_paths + plan::load", bytes, move || {
        (
            plan::validate_paths(std::slice::from_ref(&p)),
            plan::load(&p),
        )
    });
    check_report(&rep, path, bytes, &fx.known_files());
    if plan::kind_of(path) != SchemaKind::Plan {
        // validate took it for the calibration its modeline names; load for a plan, which it
        // cannot be.
        let ds = loaded
            .err()
            .unwrap_or_else(|| panic!("a calibration loaded as a plan: {}", show(bytes)));
        let as_plan = ValidationReport {
            diagnostics: ds,
            unreadable: Vec::new(),
        };
        check_report(&as_plan, path, bytes, &fx.known_files());
        return (rep, None);
    }
    match loaded {
        Ok(p) => {
            assert!(
                rep.valid(),
                "load accepted what validate refused: {}",
                rep.render_text()
            );
            (rep, Some(p))
        }
        Err(ds) => {
            assert!(!rep.valid(), "validate accepted what load refused: {ds:?}");
            assert_eq!(ds, rep.diagnostics, "load and validate disagree");
            (rep, None)
        }
    }
}

/// `softcut plan` on a plan that validated: exit 0 (feasible) or 1 (infeasible), never a panic,
/// a signal or a hang.
fn plan_binary_survives(fx: &Fixture, path: &Path) {
    let g = softcut_guarded(
        &[
            "plan".as_ref(),
            "--format".as_ref(),
            "json".as_ref(),
            path.as_os_str(),
        ],
        fx.dir.path(),
        guard(),
    );
    let text = || String::from_utf8_lossy(&std::fs::read(path).unwrap_or_default()).into_owned();
    assert!(
        !g.timed_out,
        "softcut plan HUNG on a validated plan: {}\nplan:\n{}",
        g.describe(),
        text()
    );
    match g.code {
        Some(0) | Some(1) if !g.stdout.trim().is_empty() => {
            let v: Value = serde_json::from_str(&g.stdout).expect("softcut plan JSON");
            assert_eq!(
                v["feasible"],
                Value::Bool(g.code == Some(0)),
                "{}",
                g.stdout
            );
        }
        Some(1) => assert!(
            g.stderr.contains(&path.display().to_string()),
            "an infeasible plan without a reason naming it: {}",
            g.describe()
        ),
        _ => panic!(
            "softcut plan on a validated plan: {}\nplan:\n{}",
            g.describe(),
            text()
        ),
    }
}

// ---- mutations

/// Replacements for a number: huge, tiny, NaN, infinite, negative, malformed, other types.
const NUMBERS: &[&str] = &[
    "1e308",
    "1.8e308",
    "1e309",
    "-1e309",
    "1e-308",
    "4.9e-324",
    "1e-400",
    "0",
    "-0",
    "-0.0",
    ".nan",
    "NaN",
    ".NaN",
    "nan",
    ".inf",
    "-.inf",
    "inf",
    "-1",
    "-1e6",
    "-0.001",
    "1e6",
    "1e12",
    "99999999999999999999999",
    "-9223372036854775809",
    "18446744073709551616",
    "4294967296",
    "0x10",
    "0o7",
    "1_000",
    "+1",
    "1.",
    ".5",
    "1e",
    "--1",
    "1..2",
    "",
    "~",
    "null",
    "true",
    "'1'",
    "[1]",
    "{}",
    "1 mm mm",
];

/// Factors for a number.
const FACTORS: &[f64] = &[
    0.0, 1e-3, 0.1, 0.5, 0.9, 0.99, 1.01, 1.1, 2.0, 10.0, 1e3, -1.0,
];

/// Replacements for a unit.
const UNITS: &[&str] = &[
    "mm", "m", "cm", "km", "um", "deg", "rad", "N", "kN", "N/m", "kPa", "Pa", "Hz", "kHz", "s",
    "ms", "mm/s", "m/s", "1/s", "(mm/s)/N", "Nm/rad", "N*m", "deg/s", "deg/s^2", "rad/s^2", "%",
    "furlong", "", "mm mm", "m^-1", "1/0", "/", "N/m^0", "MM", "°",
];

/// Fragments worth inserting into YAML.
const TOKENS: &[&str] = &[
    "\n",
    " ",
    "  ",
    "- ",
    "-",
    ":",
    ": ",
    "[",
    "]",
    "{",
    "}",
    ",",
    "#",
    "&a ",
    "*a",
    "!!str ",
    "!!binary ",
    "!t ",
    "'",
    "\"",
    "|",
    ">",
    "? ",
    "---\n",
    "...\n",
    "%YAML 1.2\n",
    "\t",
    "\r",
    "\r\n",
    "\\",
    "<<: ",
    "~",
    "\u{feff}",
    "é",
    "\u{2028}",
    "\0",
    "\x07",
    "version: 1\n",
    "object:\n",
    "  size: ",
    "\"200 mm\"",
    ".nan",
    "1e999",
    "depths: []\n",
    "calibration:\n  cell: /dev/zero\n",
];

#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(Index, u8),
    SetByte(Index, u8),
    Delete(Index, usize),
    InsertBytes(Index, Vec<u8>),
    InsertToken(Index, Index),
    DuplicateLine(Index, usize),
    DeleteLine(Index),
    SwapLines(Index, Index),
    Truncate(Index),
    Number(Index, Index),
    /// Multiply a number by one of [`FACTORS`] (mostly plans that still validate, for `softcut
    /// plan`).
    Scale(Index, Index),
    Unit(Index, Index),
    Indent(Index, i8),
    /// Nest the value of a line `depth` deep: flow sequence, flow mapping, block mapping, an
    /// unclosed flow sequence, or block sequences on one line (`- - - 1`).
    Nest(Index, usize, u8),
    LongNumber(Index, usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let idx = any::<Index>;
    prop_oneof![
        3 => (idx(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        2 => (idx(), any::<u8>()).prop_map(|(i, b)| Mutation::SetByte(i, b)),
        2 => (idx(), 1usize..64).prop_map(|(i, n)| Mutation::Delete(i, n)),
        1 => (idx(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, v)| Mutation::InsertBytes(i, v)),
        3 => (idx(), idx()).prop_map(|(i, t)| Mutation::InsertToken(i, t)),
        2 => (idx(), prop_oneof![4 => 1usize..4, 1 => 100usize..20_000])
            .prop_map(|(i, n)| Mutation::DuplicateLine(i, n)),
        2 => idx().prop_map(Mutation::DeleteLine),
        1 => (idx(), idx()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        1 => idx().prop_map(Mutation::Truncate),
        6 => (idx(), idx()).prop_map(|(i, r)| Mutation::Number(i, r)),
        3 => (idx(), idx()).prop_map(|(i, f)| Mutation::Scale(i, f)),
        4 => (idx(), idx()).prop_map(|(i, r)| Mutation::Unit(i, r)),
        1 => (idx(), -4i8..5).prop_map(|(i, d)| Mutation::Indent(i, d)),
        2 => (idx(), prop_oneof![1usize..40, 40usize..5_000], 0u8..5)
            .prop_map(|(i, d, s)| Mutation::Nest(i, d, s)),
        1 => (idx(), 20usize..100_000).prop_map(|(i, n)| Mutation::LongNumber(i, n)),
    ]
}

/// Byte ranges of the lines (without their '\n').
fn lines(t: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, &b) in t.iter().enumerate() {
        if b == b'\n' {
            out.push((start, i));
            start = i + 1;
        }
    }
    if start < t.len() {
        out.push((start, t.len()));
    }
    out
}

/// Byte ranges of the numbers (`-1.5e-3`, `200` in `"200 mm"`; not the 4 of `lwr4`).
fn number_spans(t: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < t.len() {
        let starts = t[i].is_ascii_digit()
            && (i == 0 || !(t[i - 1].is_ascii_alphanumeric() || matches!(t[i - 1], b'_' | b'.')));
        if !starts {
            i += 1;
            continue;
        }
        let s = if i > 0 && t[i - 1] == b'-' { i - 1 } else { i };
        let mut j = i;
        while j < t.len() {
            let c = t[j];
            let exp = matches!(c, b'e' | b'E')
                && t.get(j + 1)
                    .is_some_and(|n| n.is_ascii_digit() || matches!(n, b'-' | b'+'));
            let exp_sign = matches!(c, b'-' | b'+') && matches!(t[j - 1], b'e' | b'E');
            if c.is_ascii_digit() || c == b'.' || exp || exp_sign {
                j += 1;
            } else {
                break;
            }
        }
        out.push((s, j));
        i = j;
    }
    out
}

/// Byte ranges of the units in quoted quantities (`mm` in `"200 mm"`).
fn unit_spans(t: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for (ls, le) in lines(t) {
        let line = &t[ls..le];
        let quotes: Vec<usize> = line
            .iter()
            .enumerate()
            .filter(|(_, &b)| b == b'"')
            .map(|(i, _)| i)
            .collect();
        for pair in quotes.chunks_exact(2) {
            let (a, b) = (pair[0] + 1, pair[1]);
            let inner = &line[a..b];
            if let Some(sp) = inner.iter().position(|&c| c == b' ') {
                if inner
                    .first()
                    .is_some_and(|c| c.is_ascii_digit() || *c == b'-')
                {
                    out.push((ls + a + sp + 1, ls + b));
                }
            }
        }
    }
    out
}

fn splice(t: &mut Vec<u8>, (a, b): (usize, usize), with: &[u8]) {
    t.splice(a..b, with.iter().copied());
}

fn apply(t: &mut Vec<u8>, m: &Mutation) {
    let n = t.len();
    let at = |i: &Index| if n == 0 { 0 } else { i.index(n) };
    let ls = lines(t);
    let line = |i: &Index| (!ls.is_empty()).then(|| ls[i.index(ls.len())]);
    match m {
        Mutation::FlipBit(i, bit) if n > 0 => {
            let k = at(i);
            t[k] ^= 1 << bit;
        }
        Mutation::SetByte(i, b) if n > 0 => {
            let k = at(i);
            t[k] = *b;
        }
        Mutation::Delete(i, len) if n > 0 => {
            let k = at(i);
            t.drain(k..(k + len).min(n));
        }
        Mutation::InsertBytes(i, v) => splice(t, (at(i), at(i)), v),
        Mutation::InsertToken(i, tok) => {
            let k = at(i);
            splice(t, (k, k), TOKENS[tok.index(TOKENS.len())].as_bytes())
        }
        Mutation::DuplicateLine(i, times) => {
            if let Some((a, b)) = line(i) {
                let mut copy = t[a..b].to_vec();
                copy.push(b'\n');
                let block = copy.repeat(*times);
                splice(t, (a, a), &block);
            }
        }
        Mutation::DeleteLine(i) => {
            if let Some((a, b)) = line(i) {
                t.drain(a..(b + 1).min(n));
            }
        }
        Mutation::SwapLines(i, j) => {
            if let (Some(x), Some(y)) = (line(i), line(j)) {
                let (x, y) = if x.0 <= y.0 { (x, y) } else { (y, x) };
                if x != y {
                    let (lx, ly) = (t[x.0..x.1].to_vec(), t[y.0..y.1].to_vec());
                    splice(t, y, &lx);
                    splice(t, x, &ly);
                }
            }
        }
        Mutation::Truncate(i) => t.truncate(at(i)),
        Mutation::Number(i, r) => {
            let spans = number_spans(t);
            if !spans.is_empty() {
                let s = spans[i.index(spans.len())];
                splice(t, s, NUMBERS[r.index(NUMBERS.len())].as_bytes());
            }
        }
        Mutation::Scale(i, f) => {
            let spans = number_spans(t);
            if !spans.is_empty() {
                let s = spans[i.index(spans.len())];
                let x: Option<f64> = std::str::from_utf8(&t[s.0..s.1])
                    .ok()
                    .and_then(|v| v.parse().ok());
                if let Some(x) = x {
                    let y = x * FACTORS[f.index(FACTORS.len())];
                    splice(t, s, format!("{y}").as_bytes());
                }
            }
        }
        Mutation::Unit(i, r) => {
            let spans = unit_spans(t);
            if !spans.is_empty() {
                let s = spans[i.index(spans.len())];
                splice(t, s, UNITS[r.index(UNITS.len())].as_bytes());
            }
        }
        Mutation::Indent(i, d) => {
            if let Some((a, b)) = line(i) {
                if *d >= 0 {
                    splice(t, (a, a), &b" ".repeat(*d as usize));
                } else {
                    let lead = t[a..b].iter().take_while(|&&c| c == b' ').count();
                    let cut = lead.min(d.unsigned_abs() as usize);
                    if cut > 0 {
                        splice(t, (a, a + cut), b"\t");
                    }
                }
            }
        }
        Mutation::Nest(i, depth, style) => {
            if let Some((a, b)) = line(i) {
                let d = *depth;
                let value = match style {
                    0 => format!("{}1{}", "[".repeat(d), "]".repeat(d)),
                    1 => format!("{}1{}", "{a: ".repeat(d), "}".repeat(d)),
                    2 => {
                        (0..d.min(300))
                            .map(|k| format!("\n{}k{k}:", "  ".repeat(k + 1)))
                            .collect::<String>()
                            + " 1"
                    }
                    3 => "[".repeat(d),
                    _ => "- ".repeat(d) + "1",
                };
                let from = t[a..b]
                    .windows(2)
                    .position(|w| w == b": ")
                    .map(|p| a + p + 2)
                    .unwrap_or(a);
                splice(t, (from, b), value.as_bytes());
            }
        }
        Mutation::LongNumber(i, len) => {
            let spans = number_spans(t);
            if !spans.is_empty() {
                let s = spans[i.index(spans.len())];
                splice(t, s, "9".repeat(*len).as_bytes());
            }
        }
        _ => {}
    }
}

fn mutated(rel: &str, muts: &[Mutation]) -> Vec<u8> {
    let mut t = std::fs::read(common::root().join(rel)).expect("committed file");
    for m in muts {
        apply(&mut t, m);
    }
    t
}

// ---- arbitrary bytes

fn modeline(kind: SchemaKind) -> String {
    match kind {
        SchemaKind::Plan => String::new(),
        k => format!(
            "# yaml-language-server: $schema=../schema/{}.schema.json\n",
            k.name()
        ),
    }
}

fn kind() -> impl Strategy<Value = SchemaKind> {
    prop::sample::select(SchemaKind::ALL.to_vec())
}

/// Arbitrary bytes, or a soup of YAML fragments, under the modeline of a file kind.
fn arbitrary_file() -> impl Strategy<Value = Vec<u8>> {
    let raw = prop::collection::vec(any::<u8>(), 0..2048);
    let soup = prop::collection::vec(prop::sample::select(TOKENS.to_vec()), 0..300)
        .prop_map(|ts| ts.concat().into_bytes());
    (kind(), prop_oneof![raw, soup]).prop_map(|(k, body)| {
        let mut b = modeline(k).into_bytes();
        b.extend(body);
        b
    })
}

/// The arbitrary file at tasks/fuzz.yaml of a fixture, checked in-process.
fn arbitrary_case(bytes: &[u8]) {
    let fx = Fixture::new();
    let path = fx.path("tasks/fuzz.yaml");
    std::fs::write(&path, bytes).expect("write");
    let (rep, loaded) = load_checked(&fx, &path, bytes);
    if loaded.is_some() {
        // Only a complete plan loads; then `softcut plan` must take it too.
        assert!(rep.valid());
        plan_binary_survives(&fx, &path);
    }
}

/// A mutated plan, checked in-process; `softcut plan` when it loads and differs.
fn plan_case(rel: &str, muts: &[Mutation]) {
    let bytes = mutated(rel, muts);
    let fx = Fixture::new();
    let path = fx.path(rel);
    std::fs::write(&path, &bytes).expect("write");
    let (_, loaded) = load_checked(&fx, &path, &bytes);
    if let Some(p) = loaded {
        if plan_fingerprint(&p, fx.dir.path()) != original_fingerprint(rel) {
            plan_binary_survives(&fx, &path);
        }
    }
}

/// A mutated calibration, validated on its own and through the paper's plan.
fn calibration_case(rel: &str, muts: &[Mutation]) {
    let bytes = mutated(rel, muts);
    let fx = Fixture::new();
    let cal = fx.path(rel);
    std::fs::write(&cal, &bytes).expect("write");
    let c = cal.clone();
    let (direct, _) = guarded("plan::validate_paths(calibration)", &bytes, move || {
        plan::validate_paths(std::slice::from_ref(&c))
    });
    check_report(&direct, &cal, &bytes, &fx.known_files());

    let plan_path = fx.path(PLANS[0]);
    let (via_plan, loaded) = load_checked(&fx, &plan_path, &bytes);
    let original_kind = plan::kind_of(&common::root().join(rel));
    if plan::kind_of(&cal) == original_kind {
        // The calibration's own problems are found again, in it, through the plan.
        for d in &direct.diagnostics {
            assert!(
                via_plan
                    .diagnostics
                    .iter()
                    .any(|e| same_file(&e.file, &d.file)
                        && (e.line, e.column, &e.path, &e.message)
                            == (d.line, d.column, &d.path, &d.message)),
                "{d} is missing when the plan is validated: {}",
                via_plan.render_text()
            );
        }
        if !direct.valid() {
            assert!(!via_plan.valid());
            assert!(
                via_plan.diagnostics.iter().any(|d| d.file == plan_path
                    && d.path.starts_with("calibration.")
                    && d.severity == plan::Severity::Error),
                "the plan's reference to the invalid calibration is not flagged: {}",
                via_plan.render_text()
            );
        }
    }
    if let Some(p) = loaded {
        if plan_fingerprint(&p, fx.dir.path()) != original_fingerprint(PLANS[0]) {
            plan_binary_survives(&fx, &plan_path);
        }
    }
}

proptest! {
    #![proptest_config(config(160))]

    #[test]
    fn arbitrary_bytes_are_refused_with_located_diagnostics(bytes in arbitrary_file()) {
        arbitrary_case(&bytes);
    }
}

proptest! {
    #![proptest_config(config(192))]

    #[test]
    fn mutated_plans_load_or_are_refused_cleanly(
        plan in prop::sample::select(PLANS.to_vec()),
        muts in prop::collection::vec(mutation(), 1..5),
    ) {
        plan_case(plan, &muts);
    }
}

proptest! {
    #![proptest_config(config(160))]

    #[test]
    fn mutated_calibrations_load_or_are_refused_cleanly(
        cal in prop::sample::select(CALIBRATIONS.to_vec()),
        muts in prop::collection::vec(mutation(), 1..5),
    ) {
        calibration_case(cal, &muts);
    }
}

proptest! {
    #![proptest_config(config(12))]

    /// Numbers scaled: plans that mostly still validate, so that `softcut plan` meets many of
    /// them (the mixed mutations above leave few valid plans).
    #[test]
    fn scaled_plans_that_validate_go_through_softcut_plan(
        plan in prop::sample::select(PLANS.to_vec()),
        muts in prop::collection::vec(
            (any::<Index>(), any::<Index>()).prop_map(|(i, f)| Mutation::Scale(i, f)),
            1..3,
        ),
    ) {
        plan_case(plan, &muts);
    }
}

// ---- through the binary

/// Peak resident set of `softcut validate` on the valid paper plan (KiB).
fn validate_baseline_kib() -> u64 {
    static BASE: OnceLock<u64> = OnceLock::new();
    *BASE.get_or_init(|| {
        let g = softcut_guarded(
            &["validate", "--format", "json", PLANS[0]],
            &common::root(),
            guard(),
        );
        assert_eq!(g.code, Some(0), "{}", g.describe());
        g.peak_rss_kib
    })
}

/// `softcut validate --format json FILE` as a user would run it: exit 0/1 (2 when unreadable),
/// never a panic, a signal or a hang; the same JSON as in-process; bounded memory.
fn binary_validate(path: &Path, bytes: &[u8]) -> Value {
    let g = softcut_guarded(
        &[
            "validate".as_ref(),
            "--format".as_ref(),
            "json".as_ref(),
            path.as_os_str(),
        ],
        &common::root(),
        guard(),
    );
    let ctx = || format!("{}; input: {}", g.describe(), show(bytes));
    assert!(!g.timed_out, "softcut validate HUNG: {}", ctx());
    assert!(matches!(g.code, Some(0..=2)), "softcut validate: {}", ctx());
    let json: Value = serde_json::from_str(&g.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON document ({e}): {:?}; {}",
            g.stdout,
            ctx()
        )
    });
    assert_eq!(json["valid"], Value::Bool(g.code == Some(0)), "{}", ctx());
    let p = path.to_path_buf();
    let (rep, _) = guarded("plan::validate_paths", bytes, move || {
        plan::validate_paths(std::slice::from_ref(&p))
    });
    assert_eq!(json, rep.to_json(), "the binary and the library disagree");
    assert_eq!(g.code == Some(2), !rep.unreadable.is_empty(), "{}", ctx());
    let base = validate_baseline_kib();
    assert!(
        g.peak_rss_kib <= base + BIN_EXTRA_RSS_KIB,
        "softcut validate peaked at {} KiB, valid plan {base} KiB: {}",
        g.peak_rss_kib,
        ctx()
    );
    json
}

proptest! {
    #![proptest_config(config(16))]

    #[test]
    fn the_binary_validates_mutated_files_like_the_library(
        file in prop::sample::select(PLANS.iter().chain(CALIBRATIONS.iter()).copied().collect::<Vec<_>>()),
        muts in prop::collection::vec(mutation(), 1..4),
    ) {
        let bytes = mutated(file, &muts);
        let fx = Fixture::new();
        let path = fx.path(file);
        std::fs::write(&path, &bytes).expect("write");
        let json = binary_validate(&path, &bytes);
        for d in json["diagnostics"].as_array().into_iter().flatten() {
            let f = PathBuf::from(d["file"].as_str().unwrap_or_default());
            assert!(fx.known_files().iter().any(|k| same_file(&f, k)), "{d}");
        }
    }
}

// ---- hostile files, each in-process and through the binary

/// Files a hostile or careless hand may give, by name.
fn hostile() -> Vec<(&'static str, Vec<u8>)> {
    let max = plan::yaml::MAX_BYTES;
    let plan = std::fs::read(common::root().join(PLANS[0])).expect("plan");
    let with_cal = |cell: &str| {
        String::from_utf8_lossy(&plan)
            .replace("../calibrations/cell.yaml", cell)
            .into_bytes()
    };
    vec![
        ("empty", Vec::new()),
        ("only-a-modeline", modeline(SchemaKind::Camera).into_bytes()),
        ("one-byte-over-the-limit", vec![b' '; max + 1]),
        ("comments-up-to-the-limit", {
            let mut v = b"# c\n".repeat(max / 4);
            v.truncate(max);
            v
        }),
        ("unclosed-flow-nesting", vec![b'['; 200_000]),
        ("closed-flow-nesting", {
            let mut v = vec![b'['; 100_000];
            v.extend(vec![b']'; 100_000]);
            v
        }),
        // 10 000 deep: refused at the depth limit (30 000 deep: see the test below).
        ("block-sequence-nesting", b"- ".repeat(10_000)),
        ("many-nodes", {
            let mut v = b"[".to_vec();
            v.extend(b"0,".repeat(250_000));
            v.push(b']');
            v
        }),
        // 2 000 unknown keys (60 000: see the test below).
        ("many-keys", (0..2_000).flat_map(|i| format!("k{i}: 1\n").into_bytes()).collect()),
        ("duplicate-keys", b"version: 1\n".repeat(90_000)),
        ("one-long-scalar", {
            let mut v = b"description: ".to_vec();
            v.extend(vec![b'x'; max - 20]);
            v
        }),
        ("many-documents", b"---\n".repeat(200_000)),
        ("nul-bytes", vec![0u8; 4096]),
        ("invalid-utf8", vec![0xff, 0xfe, 0xfd, b'\n', 0xc3, 0x28]),
        ("utf16-bom", b"\xff\xfeversion: 1\n".to_vec()),
        (
            "alias-bomb",
            b"a: &a [1,1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\nc: [*b,*b,*b,*b,*b,*b,*b,*b,*b]\n"
                .to_vec(),
        ),
        ("calibration-is-dev-zero", with_cal("/dev/zero")),
        ("calibration-is-a-directory", with_cal("..")),
        ("calibration-is-the-plan", with_cal("foam-block.yaml")),
    ]
}

#[test]
fn hostile_files_are_refused_in_bounded_time_and_memory() {
    for (name, bytes) in hostile() {
        let fx = Fixture::new();
        // Where the paper's plan sits, so that its relative calibration paths resolve.
        let path = fx.path(PLANS[0]);
        std::fs::write(&path, &bytes).expect("write");
        let (rep, loaded) = load_checked(&fx, &path, &bytes);
        assert!(loaded.is_none() && !rep.valid(), "{name} was accepted");
        let p = path.clone();
        let (_, peak) = guarded(name, &bytes, move || {
            plan::validate_paths(std::slice::from_ref(&p))
        });
        eprintln!(
            "{name}: {} bytes, {peak} bytes of heap at most",
            bytes.len()
        );
        let json = binary_validate(&path, &bytes);
        assert_eq!(json["valid"], false, "{name}");
    }
}

/// The heap bound measures something: loading the paper's plan holds a plausible amount.
#[test]
fn the_heap_bound_sees_the_loader() {
    let fx = Fixture::new();
    let p = fx.path(PLANS[0]);
    let (loaded, peak) = guarded("plan::load", b"", move || plan::load(&p).is_ok());
    assert!(loaded);
    assert!(
        (64 << 10..MAX_CASE_HEAP).contains(&peak),
        "loading the paper's plan held {peak} bytes at most"
    );
}

#[test]
fn devices_directories_and_missing_files_are_refused() {
    let fx = Fixture::new();
    let missing = fx.path("tasks/missing.yaml");
    for (path, unreadable) in [
        // Devices are refused from their metadata, unread: unreadable (exit 2), like a directory.
        (PathBuf::from("/dev/zero"), true),
        (PathBuf::from("/dev/null"), true),
        (fx.path("tasks"), true),
        (missing, true),
    ] {
        let p = path.clone();
        let (rep, _) = guarded("plan::validate_paths(device)", b"", move || {
            plan::validate_paths(std::slice::from_ref(&p))
        });
        check_report(&rep, &path, b"", &[]);
        assert!(!rep.valid(), "{}", path.display());
        assert_eq!(rep.unreadable.is_empty(), !unreadable, "{}", path.display());
        binary_validate(&path, b"");
    }
}

/// A named pipe no one writes to: a blocking `open(2)` waits for a writer, forever. The loader
/// refuses it from its metadata, and opens files non-blocking and checks them again.
#[test]
fn a_fifo_is_refused_not_waited_on() {
    let fx = Fixture::new();
    let fifo = fx.path("tasks/fifo.yaml");
    let ok = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo");
    assert!(ok.success());
    let g = softcut_guarded(
        &["validate".as_ref(), fifo.as_os_str()],
        fx.dir.path(),
        Guard {
            timeout: Duration::from_secs(5),
            address_space_kib: Some(BIN_ADDRESS_SPACE_KIB),
        },
    );
    assert!(
        !g.timed_out,
        "softcut validate waits on a FIFO: {}",
        g.describe()
    );
    assert!(matches!(g.code, Some(1 | 2)), "{}", g.describe());
}

/// The mutation scanner finds what it means to mutate (else the properties above test little).
#[test]
fn the_mutations_reach_numbers_and_units() {
    let t = std::fs::read(common::root().join(PLANS[0])).expect("plan");
    let nums = number_spans(&t);
    let units = unit_spans(&t);
    let text = |s: &(usize, usize)| String::from_utf8_lossy(&t[s.0..s.1]).into_owned();
    assert!(nums.iter().any(|s| text(s) == "0.096523"));
    assert!(nums.iter().any(|s| text(s) == "-5.49"));
    assert!(
        nums.iter()
            .all(|s| s.0 == 0 || !t[s.0 - 1].is_ascii_alphanumeric()),
        "a digit inside a word (the 4 of lwr4plus) is no number"
    );
    assert!(units.iter().any(|s| text(s) == "N/m"));
    assert!(units.iter().any(|s| text(s) == "(mm/s)/N"));
    assert!(
        nums.len() > 60 && units.len() > 40,
        "{} {}",
        nums.len(),
        units.len()
    );
}

/// `- - - ... 1` on one line, 30 000 deep (60 kB): `softcut validate` dies of a stack overflow
/// (SIGABRT, exit 134) from about 20 300 deep when parsed with yaml-rust2's recursive
/// `Parser::load`. Fixed: `plan::yaml` drives the parser's events itself and stops at the depth
/// limit.
#[test]
fn deep_block_sequences_are_refused_not_overflowing() {
    let fx = Fixture::new();
    let path = fx.path("tasks/deep.yaml");
    std::fs::write(&path, "- ".repeat(30_000) + "1\n").expect("write");
    let g = softcut_guarded(
        &["validate".as_ref(), path.as_os_str()],
        fx.dir.path(),
        guard(),
    );
    assert_eq!(g.code, Some(1), "{}", g.describe());
    assert!(g.stderr.contains("deep.yaml:1:"), "{}", g.stderr);
    assert!(
        g.stderr.contains("nesting deeper than 32 levels"),
        "{}",
        g.stderr
    );
}

/// 60 000 unknown top-level keys (540 kB, under the size limit): `softcut validate` took about
/// 18 s on the CI machine, 2.4 s for 20 000: quadratic (each key checked against every earlier
/// one for duplicates, every diagnostic located by a scan). Fixed: duplicates are found in a set,
/// at most `plan::MAX_DIAGNOSTICS_PER_FILE` diagnostics a file are kept (then one saying how many
/// more), and 60 000 keys are over the value limit anyway. The guard here is a hang guard, ten
/// times the linear cost.
#[test]
fn many_unknown_keys_are_reported_promptly() {
    for (keys, head) in [(60_000, ""), (45_000, "version: 1\n")] {
        let fx = Fixture::new();
        let path = fx.path("tasks/keys.yaml");
        let text: String = (0..keys).map(|i| format!("k{i}: 1\n")).collect();
        std::fs::write(&path, format!("{head}{text}")).expect("write");
        let g = softcut_guarded(
            &[
                "validate".as_ref(),
                "--format".as_ref(),
                "json".as_ref(),
                path.as_os_str(),
            ],
            fx.dir.path(),
            Guard {
                timeout: Duration::from_secs(5),
                address_space_kib: Some(BIN_ADDRESS_SPACE_KIB),
            },
        );
        assert!(!g.timed_out, "{}", g.describe());
        assert_eq!(g.code, Some(1), "{}", g.describe());
        let json: Value = serde_json::from_str(&g.stdout).expect("JSON");
        let ds = json["diagnostics"].as_array().cloned().unwrap_or_default();
        assert!(
            !ds.is_empty() && ds.len() <= plan::MAX_DIAGNOSTICS_PER_FILE + 1,
            "{} diagnostics",
            ds.len()
        );
        if ds.len() > plan::MAX_DIAGNOSTICS_PER_FILE {
            let last = ds.last().and_then(|d| d["message"].as_str()).unwrap_or("");
            assert!(
                last.starts_with("and ") && last.contains(" more "),
                "{last}"
            );
        }
    }
}

/// `[0,0,0,...]` filling the 1 MiB limit (524 287 values): the loader holds 103 MiB at once
/// (`softcut validate` peaks at 162 MiB resident against 55 MiB for a valid plan), about 100
/// bytes per byte of input (FOUND, not yet fixed: `plan::yaml`'s builder notes "more than 100000
/// values" but goes on building every node to the end of the file). 500 kB of them (in
/// [`hostile`]) hold 57 MiB, just under the bound. Fixed: the parse ends at the first problem,
/// and the scanner reads at most `plan::yaml::MAX_LOOKAHEAD` bytes ahead of an event (it queues
/// a flow collection's tokens to its end).
#[test]
fn a_megabyte_of_values_is_refused_in_bounded_memory() {
    // At the top, and as a field's value (where the scanner need not queue them).
    for head in [&b"["[..], b"version: 1\ndescription: ["] {
        let fx = Fixture::new();
        let path = fx.path(PLANS[0]);
        let mut bytes = head.to_vec();
        bytes.extend(b"0,".repeat((plan::yaml::MAX_BYTES - head.len()) / 2 - 1));
        bytes.extend(b"0]");
        std::fs::write(&path, &bytes).expect("write");
        let (rep, _) = load_checked(&fx, &path, &bytes);
        assert!(!rep.valid());
        let p = path.clone();
        let (_, peak) = guarded("plan::validate_paths", &bytes, move || {
            plan::validate_paths(std::slice::from_ref(&p))
        });
        eprintln!("{}: {peak} bytes of heap at most", rep.render_text());
    }
}
