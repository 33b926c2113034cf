//! What a run tells the person watching it, on stderr (stdout holds only its result).
//!
//! - On a terminal: a bar (passage, phase, where the blade is along the curve, simulated time),
//!   with the passage and supervisor lines printed above it, as cargo prints its status lines.
//! - Anywhere else (CI, `| tee log`, systemd): plain lines, one when a passage starts and one when
//!   it ends, every supervisor reaction, and a heartbeat every [`HEARTBEAT_S`] of wall time
//!   (`still running... [20 s elapsed] ...`, like terraform), so a log never goes silent.
//! - `-v` (or `SOFTCUT_TRACE=1`, its older spelling) adds every controller event as a readable line:
//!   phase transitions, vision lost and recovered.
//! - `-q` prints none of it (errors still go to stderr).
//!
//! Passages are numbered from 0, as in summary.json, `softcut plan`, the recording and the figures.

use std::io::Write;
use std::sync::OnceLock;

use crate::control::{Event, EventKind};
use crate::runner::Progress;

/// Default interval of the heartbeat when stderr is not a terminal (s of wall time).
pub const HEARTBEAT_S: f64 = 10.0;
/// Environment variable that sets the heartbeat interval (s; 0: on every update, 10 times a second).
pub const HEARTBEAT_ENV: &str = "SOFTCUT_HEARTBEAT_S";
/// The old switch for `-v`.
pub const TRACE_ENV: &str = "SOFTCUT_TRACE";

/// How much a command says on stderr besides its errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Verbosity {
    /// `-q`: errors only.
    Quiet,
    /// Progress, passage lines, supervisor reactions, notes.
    Normal,
    /// `-v`: and every controller event.
    Verbose,
}

static VERBOSITY: OnceLock<Verbosity> = OnceLock::new();

/// The verbosity of the flags: `-q` wins over `-v`; `SOFTCUT_TRACE` (set and not `0`) means `-v`.
pub fn verbosity_of(quiet: bool, verbose: u8, trace_env: Option<&std::ffi::OsStr>) -> Verbosity {
    if quiet {
        Verbosity::Quiet
    } else if verbose > 0 || trace_env.is_some_and(|v| v != "0" && !v.is_empty()) {
        Verbosity::Verbose
    } else {
        Verbosity::Normal
    }
}

/// Set once by `cli::main` from the global flags.
pub fn set_verbosity(v: Verbosity) {
    let _ = VERBOSITY.set(v);
}

/// The process's verbosity ([`Verbosity::Normal`] until set).
pub fn verbosity() -> Verbosity {
    VERBOSITY.get().copied().unwrap_or(Verbosity::Normal)
}

/// A note on stderr, unless `-q`.
pub fn note(msg: impl std::fmt::Display) {
    if verbosity() > Verbosity::Quiet {
        eprintln!("{msg}");
    }
}

/// The heartbeat interval: [`HEARTBEAT_ENV`] if it is a number of seconds in 0..=3600, else
/// [`HEARTBEAT_S`].
pub fn heartbeat_interval(env: Option<&std::ffi::OsStr>) -> f64 {
    env.and_then(|v| v.to_str())
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|v| (0.0..=3600.0).contains(v))
        .unwrap_or(HEARTBEAT_S)
}

/// One event as a readable line (`-v`), `None` for what the normal lines already say.
fn event_line(e: &Event) -> String {
    match &e.kind {
        EventKind::Phase { passage, from, to } => format!(
            "{:>9.3} s  passage {passage}: {} -> {}: {}",
            e.t_s,
            from.as_str(),
            to.as_str(),
            e.reason
        ),
        EventKind::VisionLost => format!("{:>9.3} s  vision lost: {}", e.t_s, e.reason),
        EventKind::VisionRecovered => format!("{:>9.3} s  vision recovered: {}", e.t_s, e.reason),
        EventKind::Safety => format!("{:>9.3} s  supervisor: {}", e.t_s, e.reason),
        EventKind::Finished { separated } => format!(
            "{:>9.3} s  finished ({}): {}",
            e.t_s,
            if *separated {
                "separated"
            } else {
                "not separated"
            },
            e.reason
        ),
    }
}

/// Where the reporter's lines go.
enum Sink<W: Write> {
    /// stderr is a terminal: the bar, lines above it.
    Bar(indicatif::ProgressBar),
    /// Plain lines, with the heartbeat.
    Lines(W),
    /// `-q`.
    Silent,
}

/// Turns a run's [`Progress`] into what the watcher sees (see the module's doc).
pub struct Reporter<W: Write> {
    sink: Sink<W>,
    verbose: bool,
    heartbeat_s: f64,
    next_heartbeat_s: f64,
    /// The passage the last update was in, and whether its start was announced.
    current: Option<usize>,
}

impl Reporter<std::io::Stderr> {
    /// The reporter of this process: the bar on a terminal, lines otherwise, per [`verbosity`]
    /// and [`HEARTBEAT_ENV`].
    pub fn stderr() -> Self {
        use std::io::IsTerminal;
        let v = verbosity();
        let heartbeat = heartbeat_interval(std::env::var_os(HEARTBEAT_ENV).as_deref());
        if v == Verbosity::Quiet {
            Reporter::new(Sink::Silent, false, heartbeat)
        } else if std::io::stderr().is_terminal() {
            let b = indicatif::ProgressBar::new(1000);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{spinner} passage {prefix} [{bar:30}] {msg}",
            ) {
                b.set_style(style.progress_chars("=> "));
            }
            Reporter::new(Sink::Bar(b), v == Verbosity::Verbose, heartbeat)
        } else {
            Reporter::lines(std::io::stderr(), v == Verbosity::Verbose, heartbeat)
        }
    }
}

impl<W: Write> Reporter<W> {
    fn new(sink: Sink<W>, verbose: bool, heartbeat_s: f64) -> Self {
        Reporter {
            sink,
            verbose,
            heartbeat_s,
            next_heartbeat_s: heartbeat_s,
            current: None,
        }
    }

    /// Plain lines into `out` (what a pipe gets), a heartbeat every `heartbeat_s` of wall time.
    pub fn lines(out: W, verbose: bool, heartbeat_s: f64) -> Self {
        Reporter::new(Sink::Lines(out), verbose, heartbeat_s)
    }

    fn say(&mut self, line: &str) {
        match &mut self.sink {
            Sink::Bar(b) => b.println(line),
            Sink::Lines(w) => {
                let _ = writeln!(w, "{line}");
            }
            Sink::Silent => {}
        }
    }

    /// Where the run is, in one line (the bar's message and the heartbeat's tail).
    fn state(p: &Progress) -> String {
        let mut s = format!(
            "{}, {:.0} of {:.0} mm along the curve",
            p.phase,
            p.s_m * 1e3,
            p.curve_length_m * 1e3
        );
        if let Some(through) = p.through_s_m {
            s += &format!(", cut through to {:.0} mm", through * 1e3);
        }
        s += &format!(
            ", sim {:.1} s ({:.0}x real time)",
            p.sim_time_s, p.realtime_factor
        );
        s
    }

    /// One update of the run.
    pub fn update(&mut self, p: &Progress) {
        if matches!(self.sink, Sink::Silent) {
            return;
        }
        if self.current != Some(p.passage) {
            self.current = Some(p.passage);
            let depth = p
                .passages
                .get(p.passage)
                .map(|s| format!(" at depth {:.1} mm", s.depth_m * 1e3))
                .unwrap_or_default();
            self.say(&format!(
                "passage {} of 0-{} started{depth} (sim {:.1} s)",
                p.passage,
                p.max_passages.saturating_sub(1),
                p.sim_time_s
            ));
        }
        for e in p.events {
            if self.verbose {
                self.say(&event_line(e));
            }
            match &e.kind {
                // The blade leaves the material: the passage's result.
                EventKind::Phase { passage, from, to }
                    if from.in_material() && !to.in_material() =>
                {
                    let (reached, peak) = p
                        .passages
                        .get(*passage)
                        .map(|s| (s.reached_s_m, s.peak_force_n))
                        .unwrap_or((0.0, 0.0));
                    self.say(&format!(
                        "passage {passage} ended: reached {:.1} of {:.1} mm, peak resistive force {:.2} N: {}",
                        reached * 1e3,
                        p.curve_length_m * 1e3,
                        peak,
                        e.reason
                    ));
                }
                EventKind::Safety if !self.verbose => {
                    self.say(&format!("{:.3} s  supervisor: {}", e.t_s, e.reason))
                }
                _ => {}
            }
        }
        match &mut self.sink {
            Sink::Bar(b) => {
                b.set_prefix(format!("{}", p.passage));
                b.set_position((p.cut_fraction.clamp(0.0, 1.0) * 1000.0) as u64);
                b.set_message(Self::state(p));
            }
            Sink::Lines(_) => {
                if p.wall_time_s >= self.next_heartbeat_s {
                    // The next beat an interval after this one (never a burst after a stall).
                    self.next_heartbeat_s = p.wall_time_s + self.heartbeat_s;
                    let line = format!(
                        "still running... [{:.0} s elapsed] passage {}: {}",
                        p.wall_time_s,
                        p.passage,
                        Self::state(p)
                    );
                    self.say(&line);
                }
            }
            Sink::Silent => {}
        }
    }

    /// The run is over: the bar goes away (the summary follows on stdout).
    pub fn finish(&mut self) {
        match &mut self.sink {
            Sink::Bar(b) => b.finish_and_clear(),
            Sink::Lines(w) => {
                let _ = w.flush();
            }
            Sink::Silent => {}
        }
    }

    /// What a line reporter wrote (tests).
    pub fn into_inner(self) -> Option<W> {
        match self.sink {
            Sink::Lines(w) => Some(w),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Phase;
    use crate::runner::PassageSummary;

    fn progress<'a>(
        wall: f64,
        passage: usize,
        events: &'a [Event],
        passages: &'a [PassageSummary],
    ) -> Progress<'a> {
        Progress {
            passage,
            max_passages: 40,
            phase: "cut",
            cut_fraction: 0.45,
            s_m: 0.081,
            curve_length_m: 0.18,
            through_s_m: Some(0.02),
            sim_time_s: 120.25,
            wall_time_s: wall,
            realtime_factor: 38.0,
            events,
            passages,
        }
    }

    fn summary(index: usize, reached: f64, peak: f64) -> PassageSummary {
        PassageSummary {
            index,
            depth_m: 0.1,
            reached_s_m: reached,
            peak_force_n: peak,
            end: "running".into(),
        }
    }

    #[test]
    fn heartbeat_every_interval_of_wall_time_not_of_updates() {
        let mut r = Reporter::lines(Vec::new(), false, 10.0);
        let log = [summary(0, 0.0, 0.0)];
        // Updates every 0.1 s for 35 s of wall time: beats at 10, 20 and 30 s, no more.
        for k in 0..=350 {
            r.update(&progress(k as f64 * 0.1, 0, &[], &log));
        }
        let text = String::from_utf8(r.into_inner().unwrap()).unwrap();
        let beats: Vec<&str> = text
            .lines()
            .filter(|l| l.starts_with("still running..."))
            .collect();
        assert_eq!(beats.len(), 3, "{text}");
        assert!(beats[0].starts_with("still running... [10 s elapsed] passage 0: cut, 81 of 180 mm along the curve, cut through to 20 mm, sim 120.2 s (38x real time)"), "{}", beats[0]);
        assert!(beats[1].contains("[20 s elapsed]"), "{}", beats[1]);
        assert!(beats[2].contains("[30 s elapsed]"), "{}", beats[2]);
        // The passage's start once, before any beat.
        assert_eq!(
            text.lines().next(),
            Some("passage 0 of 0-39 started at depth 100.0 mm (sim 120.2 s)")
        );
        assert_eq!(text.matches("started").count(), 1);
    }

    #[test]
    fn passage_end_line_from_the_event_and_the_log() {
        let mut r = Reporter::lines(Vec::new(), false, 1e9);
        let log = [summary(0, 0.18, 5.0), summary(1, 0.081, 6.27)];
        let ev = [Event {
            t_s: 61.5,
            kind: EventKind::Phase {
                passage: 1,
                from: Phase::Slice,
                to: Phase::Retract,
            },
            reason: "tool point rose out of the material".into(),
        }];
        r.update(&progress(1.0, 1, &ev, &log));
        let text = String::from_utf8(r.into_inner().unwrap()).unwrap();
        assert!(
            text.contains("passage 1 ended: reached 81.0 of 180.0 mm, peak resistive force 6.27 N: tool point rose out of the material"),
            "{text}"
        );
        // Not verbose: the transition itself is not printed.
        assert!(!text.contains("slice -> retract"), "{text}");
    }

    #[test]
    fn verbose_prints_every_event_readably() {
        let mut r = Reporter::lines(Vec::new(), true, 1e9);
        let log = [summary(0, 0.0, 0.0)];
        let ev = [
            Event {
                t_s: 3.25,
                kind: EventKind::Phase {
                    passage: 0,
                    from: Phase::Approach,
                    to: Phase::Descend,
                },
                reason: "above the start".into(),
            },
            Event {
                t_s: 4.5,
                kind: EventKind::VisionLost,
                reason: "no dots".into(),
            },
        ];
        r.update(&progress(1.0, 0, &ev, &log));
        let text = String::from_utf8(r.into_inner().unwrap()).unwrap();
        assert!(
            text.contains("    3.250 s  passage 0: approach -> descend: above the start"),
            "{text}"
        );
        assert!(text.contains("    4.500 s  vision lost: no dots"), "{text}");
        // No Rust Debug dumps.
        assert!(!text.contains("Phase {"), "{text}");
    }

    #[test]
    fn flags_and_environment() {
        use std::ffi::OsStr;
        assert_eq!(
            verbosity_of(true, 1, Some(OsStr::new("1"))),
            Verbosity::Quiet
        );
        assert_eq!(verbosity_of(false, 1, None), Verbosity::Verbose);
        assert_eq!(
            verbosity_of(false, 0, Some(OsStr::new("1"))),
            Verbosity::Verbose
        );
        assert_eq!(
            verbosity_of(false, 0, Some(OsStr::new("0"))),
            Verbosity::Normal
        );
        assert_eq!(verbosity_of(false, 0, None), Verbosity::Normal);
        assert_eq!(heartbeat_interval(Some(OsStr::new("2.5"))), 2.5);
        assert_eq!(heartbeat_interval(Some(OsStr::new("-1"))), HEARTBEAT_S);
        assert_eq!(heartbeat_interval(Some(OsStr::new("x"))), HEARTBEAT_S);
        assert_eq!(heartbeat_interval(None), HEARTBEAT_S);
    }
}
