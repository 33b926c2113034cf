//! `softcut bench`: this machine against the control cycle.
//!
//! Three measurements, each with `std::time::Instant` around one call and percentiles over all
//! samples (nearest rank):
//! - tick: [`CutterController::tick`] (force filter, FK + Jacobian of eq. 1, passage machine,
//!   Fig. 3's law, the QP of Section IV, the supervisor) in closed loop along the plan on a
//!   perfect plant ([`ClosedLoop`]);
//! - qp: [`VelocityQp::solve`] alone on the very problems the controller solved in that loop;
//! - vision: [`DotDetector::detect`] plus [`VisionGeometry::correction`] (eqs. 17-19) on frames
//!   rendered once, before timing, by the synthetic camera from the start pose.
//!
//! The same closed loop drives the criterion bench `benches/tick.rs`.
#![allow(non_snake_case)]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Vector6};
use serde::Serialize;

use super::{exit, Format};
use crate::cell::{GrayImage, JointState, Joints, WrenchSample};
use crate::control::vision::VisionGeometry;
use crate::control::{ControllerOptions, CutterController, Reaction, TickInput, TickOutput};
use crate::kinematics::{jacobian_in, Chain};
use crate::plan::model::{Plan, DOF};
use crate::qp::{JointLimits, QpInput, QpSettings, VelocityQp};
use crate::runner::{self, PlanRef, RunError};
use crate::sim::camera::{Renderer, TopSurface};
use crate::sim::{SimCell, SimOptions};
use crate::trajectory::Curve;
use crate::vision::{self, DotDetector};

/// Distinct camera frames rendered up front; the vision samples cycle through them.
pub const RENDERED_FRAMES: usize = 4;
/// Least and most vision samples per run (the camera's frame count over the ticks, clamped).
pub const VISION_SAMPLES: (usize, usize) = (10, 300);

#[derive(Debug, clap::Args)]
#[command(after_help = super::help::after_help(super::help::BENCH_EXAMPLES))]
pub struct BenchArgs {
    /// The plan whose trajectory the tick is measured on [default: the project's
    /// tasks/foam-block.yaml: $SOFTCUT_PROJECT, else the nearest directory at or above the
    /// working directory holding tasks/ and calibrations/, else the tree softcut was built from].
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// The cycle to measure against, in microseconds [default: the plan's control period].
    #[arg(long, value_name = "US", value_parser = cycle_us)]
    pub cycle_us: Option<f64>,
    /// Number of controller ticks to time (the closed loop restarts the plan if it ends sooner).
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub ticks: u64,
    /// `text`: a table and the verdict on stdout; `json`: one JSON document on stdout.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

/// The bounds of `--cycle-us`: 1 us to 1 s (the KRC's FRI period is 1-100 ms; a tighter cycle
/// tells the headroom).
pub const CYCLE_US_RANGE: (f64, f64) = (1.0, 1e6);

fn cycle_us(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number of microseconds"))?;
    let (lo, hi) = CYCLE_US_RANGE;
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} us is outside {lo} to {hi} us"))
    }
}

/// Whether more than 0.1 % of the ticks overran the cycle: the machine is too slow for it
/// (exit 5). The verdict of [`render_text`] says the same.
pub fn too_slow(r: &BenchReport) -> bool {
    r.tick_us.p999 >= r.cycle_budget_us
}

/// Why the bench could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The plan cannot be run (start configurations, controller).
    #[error("the plan cannot be run: {0}")]
    Plan(String),
    /// The simulated camera or the vision pipeline could not be set up.
    #[error("vision setup: {0}")]
    Vision(String),
}

impl BenchError {
    /// Exit code of the command-line contract.
    pub fn exit_code(&self) -> u8 {
        match self {
            BenchError::Plan(_) => exit::INVALID,
            BenchError::Vision(_) => exit::USAGE,
        }
    }
}

impl From<RunError> for BenchError {
    fn from(e: RunError) -> Self {
        match e {
            RunError::Infeasible(m) => BenchError::Plan(m),
            other => BenchError::Vision(other.to_string()),
        }
    }
}

/// One tick of the closed loop.
#[derive(Debug, Clone)]
pub struct Step {
    /// Wall time of the `tick` call alone.
    pub elapsed: Duration,
    /// What the controller was given.
    pub input: TickInput,
    /// The QP problem the controller solved this tick (None when it solved none, e.g. the
    /// finishing tick), rebuilt from the measured joints (J_O of eq. 1) and the recorded V*.
    pub qp_input: Option<QpInput>,
    pub output: TickOutput,
    /// The plan ended (or the supervisor stopped it) on this tick; the next tick restarts it.
    pub restarted: bool,
}

/// The cutter's controller in closed loop along a plan on a perfect plant: every command
/// `q_cmd`, `qdot_cmd` is the next measured joint state, the force sensor reads its calibrated
/// bias and the calibrated tool's weight at the measured orientation (zero contact wrench) with a
/// fresh timestamp every tick, there is no vision, and the
/// puller rests at its grasp. Starts from [`runner::start_configurations`]; when the plan
/// finishes or is stopped, it starts over from there (time keeps running).
pub struct ClosedLoop<'a> {
    plan: &'a Plan,
    q0_cutter: Joints,
    q0_puller: Joints,
    controller: CutterController,
    chain: Chain<DOF>,
    X_OW: Isometry3<f64>,
    q_preferred: Joints,
    dt: f64,
    bias_S: Vector6<f64>,
    /// The calibrated tool, and the sensor frame in the tool frame (X_FT^-1 X_FS).
    tool: crate::hw::netft::ToolMass,
    X_TS: Isometry3<f64>,
    /// One count of the sensor's force output (N).
    count_n: f64,
    k: u64,
    cutter: JointState,
    restarts: usize,
}

fn controller_for(plan: &Plan) -> Result<CutterController, BenchError> {
    let c = CutterController::new(plan).map_err(|e| BenchError::Plan(e.to_string()))?;
    Ok(c.with_options(ControllerOptions {
        force: true,
        vision: false,
        pull: true,
    }))
}

impl<'a> ClosedLoop<'a> {
    pub fn new(plan: &'a Plan) -> Result<Self, BenchError> {
        let (q0_cutter, q0_puller) = runner::start_configurations(plan)?;
        let cal = &plan.calibration;
        let chain = Chain::cutter(cal).map_err(|e| BenchError::Plan(e.to_string()))?;
        if cal.cutter.q_preferred.len() != DOF {
            return Err(BenchError::Plan("q_preferred must have 7 entries".into()));
        }
        Ok(Self {
            plan,
            q0_cutter,
            q0_puller,
            controller: controller_for(plan)?,
            chain,
            X_OW: plan.object.X_WO.inverse(),
            q_preferred: Joints::from_iterator(cal.cutter.q_preferred.iter().copied()),
            dt: cal.cell.control_period_s,
            bias_S: cal.force_sensor.bias,
            tool: crate::control::force::tool_mass(&cal.force_sensor),
            X_TS: cal.cell.X_FT_cutter.inverse() * cal.force_sensor.X_FS,
            count_n: 1.0 / cal.force_sensor.counts_per_force.max(1.0),
            k: 0,
            cutter: JointState {
                t_s: 0.0,
                q: q0_cutter,
                qdot: Joints::zeros(),
            },
            restarts: 0,
        })
    }

    /// The start configurations of both arms.
    pub fn start_configurations(&self) -> (Joints, Joints) {
        (self.q0_cutter, self.q0_puller)
    }

    /// A QP with the controller's limits and settings, to re-solve [`Step::qp_input`] alone.
    pub fn velocity_qp(&self) -> Result<VelocityQp, BenchError> {
        let limits = JointLimits::from_model(&self.plan.calibration.cutter, &self.plan.limits)
            .map_err(|e| BenchError::Plan(e.to_string()))?;
        VelocityQp::new(limits, QpSettings::default()).map_err(|e| BenchError::Plan(e.to_string()))
    }

    /// How many times the plan ended and was started over.
    pub fn restarts(&self) -> usize {
        self.restarts
    }

    /// The cutter's chain (X_WB_cutter, X_FT_cutter).
    pub fn chain(&self) -> &Chain<DOF> {
        &self.chain
    }

    /// Pose of W in O.
    pub fn X_OW(&self) -> &Isometry3<f64> {
        &self.X_OW
    }

    /// The next tick's input: the measured state of the perfect plant.
    fn input(&self) -> TickInput {
        let t = self.k as f64 * self.dt;
        TickInput {
            t_s: t,
            cutter: JointState {
                t_s: t,
                ..self.cutter
            },
            puller: JointState {
                t_s: t,
                q: self.q0_puller,
                qdot: Joints::zeros(),
            },
            // The sensor's bias, the tool's weight and its last-count flicker (a live reading
            // never repeats for long: the supervisor takes one that does as stuck).
            wrench: Some(WrenchSample {
                t_s: t,
                wrench_S: self.bias_S
                    + crate::tool_weight::tool_weight_S(
                        &self.tool,
                        &(self.chain.fk(&self.cutter.q).rotation * self.X_TS.rotation),
                    )
                    + Vector6::new(self.count_n * (self.k % 2) as f64, 0.0, 0.0, 0.0, 0.0, 0.0),
            }),
            puller_wrench: None,
            vision: None,
        }
    }

    /// Run one tick, timing only [`CutterController::tick`], and feed the command back.
    pub fn step(&mut self) -> Step {
        let input = self.input();
        let qdot_prev = *self.controller.qdot_prev();
        let t0 = Instant::now();
        let output = self.controller.tick(&input);
        let elapsed = t0.elapsed();
        let qp_input = (!output.terms.qp.status.is_empty()
            && !output.terms.qp.status.starts_with("error"))
        .then(|| {
            let (_, J_W) = self.chain.fk_jacobian(&input.cutter.q);
            QpInput {
                J: jacobian_in(&self.X_OW.rotation, &J_W),
                V_star: Vector6::from_column_slice(&output.terms.V_star_O),
                weights: Vector6::repeat(1.0),
                q: input.cutter.q,
                qdot_prev,
                q_preferred: self.q_preferred,
                dt: self.dt,
            }
        });
        self.k += 1;
        let stopped = output
            .safety
            .as_ref()
            .is_some_and(|s| s.reaction == Reaction::Stop);
        let restarted = output.finished.is_some() || stopped;
        if restarted {
            self.restart();
        } else {
            self.cutter.q = output.cutter.q_cmd;
            self.cutter.qdot = output.cutter.qdot_cmd;
        }
        Step {
            elapsed,
            input,
            qp_input,
            output,
            restarted,
        }
    }

    fn restart(&mut self) {
        // Built before from the same plan: cannot fail now, but keep the old one if it does.
        if let Ok(c) = controller_for(self.plan) {
            self.controller = c;
        }
        self.cutter.q = self.q0_cutter;
        self.cutter.qdot = Joints::zeros();
        self.restarts += 1;
    }
}

/// The vision pipeline of one frame, set up as the runner sets it up.
pub struct VisionBench {
    frames: Vec<GrayImage>,
    detector: DotDetector,
    geometry: VisionGeometry,
    curve: Curve,
    X_OC: Isometry3<f64>,
    s_tool: f64,
    t_frame: f64,
}

impl VisionBench {
    /// Render [`RENDERED_FRAMES`] frames from the cutter's start pose `q0_cutter` (the puller at
    /// `q0_puller`) with the synthetic camera, on the simulated cell's (placed) block.
    pub fn new(plan: &Plan, q0_cutter: Joints, q0_puller: Joints) -> Result<Self, BenchError> {
        let cal = &plan.calibration;
        let verr = |e: &dyn std::fmt::Display| BenchError::Vision(e.to_string());
        let sim = SimCell::new(plan, SimOptions::default(), q0_cutter, q0_puller)
            .map_err(|e| verr(&e))?;
        let X_WC = sim.camera_pose_W();
        let dots_W = sim.dots_W();
        let top = TopSurface {
            X_WO: plan.object.X_WO,
            size: plan.object.size,
        };
        let dot_d = plan.object.markers.diameter_m;
        let mut renderer = Renderer::new(&cal.camera, 0).map_err(|e| verr(&e))?;
        let frames = (0..RENDERED_FRAMES)
            .map(|_| renderer.render(&X_WC, &top, &dots_W, dot_d))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| verr(&e))?;
        let range =
            vision::diameter_range_px(&cal.camera, dot_d, (0.05, 1.0)).map_err(|e| verr(&e))?;
        let detector = DotDetector::new(&cal.camera, range).map_err(|e| verr(&e))?;
        let curve = Curve::new(&plan.curve).map_err(|e| verr(&e))?;
        let X_OW = plan.object.X_WO.inverse();
        let chain = Chain::cutter(cal).map_err(|e| verr(&e))?;
        let x_tool = (X_OW * chain.fk(&q0_cutter)).translation.x;
        Ok(Self {
            frames,
            detector,
            geometry: VisionGeometry::new(plan),
            s_tool: curve.arc_length(x_tool),
            curve,
            X_OC: X_OW * X_WC,
            t_frame: 0.0,
        })
    }

    /// Detect the dots of frame `i` (cyclically) and compute the vision correction
    /// (eqs. 17-19). Returns the wall time of both and whether a correction came out.
    pub fn sample(&mut self, i: usize) -> (Duration, bool) {
        let Some(frame) = self.frames.get(i % self.frames.len().max(1)) else {
            return (Duration::ZERO, false);
        };
        let t0 = Instant::now();
        let ok = match self.detector.detect(frame) {
            Ok(points) => self
                .geometry
                .correction(
                    &self.curve,
                    self.t_frame,
                    &points,
                    &self.X_OC,
                    self.s_tool,
                    None,
                    None,
                )
                .is_ok(),
            Err(_) => false,
        };
        (t0.elapsed(), ok)
    }
}

/// Percentiles of a set of durations (nearest rank: the smallest sample with at least p of all
/// samples at or below it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// The nearest-rank percentile `p` in [0, 1] of `sorted` (ascending); 0 for no samples.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let n = sorted.len();
    // The small tolerance keeps e.g. 0.99 * 1000 at rank 990 despite rounding.
    let rank = (p * n as f64 - 1e-9).ceil() as usize;
    let i = rank.clamp(1, n) - 1;
    sorted.get(i).copied().unwrap_or(0.0)
}

impl Percentiles {
    /// Percentiles of `samples` in the unit `unit_s` (e.g. 1e-6 s for microseconds).
    pub fn of(samples: &[Duration], unit_s: f64) -> Self {
        // Whole nanoseconds over the unit in nanoseconds: one correctly rounded division.
        let unit_ns = unit_s * 1e9;
        let mut v: Vec<f64> = samples
            .iter()
            .map(|d| d.as_nanos() as f64 / unit_ns)
            .collect();
        v.sort_by(f64::total_cmp);
        Percentiles {
            p50: percentile(&v, 0.50),
            p99: percentile(&v, 0.99),
            p999: percentile(&v, 0.999),
            max: v.last().copied().unwrap_or(0.0),
        }
    }
}

/// Median and 99th percentile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct P50P99 {
    pub p50: f64,
    pub p99: f64,
}

impl From<Percentiles> for P50P99 {
    fn from(p: Percentiles) -> Self {
        P50P99 {
            p50: p.p50,
            p99: p.p99,
        }
    }
}

/// What the closed loop went through (extension of the contract).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LoopStats {
    /// Ticks whose QP took the fast path (no bound active).
    pub qp_unconstrained: usize,
    /// Ticks whose QP went through Clarabel (a bound active).
    pub qp_clarabel: usize,
    /// Ticks with a supervisor reaction.
    pub safety_events: usize,
    /// Times the plan ended and was started over.
    pub restarts: usize,
}

/// The `softcut bench` result (contract fields first, then extensions).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchReport {
    /// The plan's control period (us).
    pub cycle_budget_us: f64,
    pub tick_us: Percentiles,
    pub qp_us: P50P99,
    pub vision_ms: P50P99,
    pub ticks: u64,
    pub plan: PlanRef,
    /// Vision samples timed, and how many of them gave a correction.
    pub vision_frames: usize,
    pub vision_corrections: usize,
    #[serde(rename = "loop")]
    pub loop_stats: LoopStats,
}

/// Time `ticks` closed-loop ticks, the QP on each of their problems, and the vision pipeline.
pub fn measure(
    plan: &Plan,
    plan_ref: PlanRef,
    ticks: u64,
    cycle_us: Option<f64>,
) -> Result<BenchReport, BenchError> {
    let mut cl = ClosedLoop::new(plan)?;
    let mut qp = cl.velocity_qp()?;
    let n = usize::try_from(ticks).unwrap_or(usize::MAX);
    let mut tick_t = Vec::with_capacity(n.min(10_000_000));
    let mut qp_t = Vec::with_capacity(n.min(10_000_000));
    let mut stats = LoopStats {
        qp_unconstrained: 0,
        qp_clarabel: 0,
        safety_events: 0,
        restarts: 0,
    };
    for _ in 0..ticks {
        let step = cl.step();
        tick_t.push(step.elapsed);
        if step.output.safety.is_some() {
            stats.safety_events += 1;
        }
        if let Some(input) = &step.qp_input {
            let t0 = Instant::now();
            let sol = qp.solve(input);
            qp_t.push(t0.elapsed());
            match sol {
                Ok(s) if s.iterations == 0 => stats.qp_unconstrained += 1,
                Ok(_) => stats.qp_clarabel += 1,
                Err(_) => {}
            }
        }
    }
    stats.restarts = cl.restarts();

    let (q0_c, q0_p) = cl.start_configurations();
    let mut vb = VisionBench::new(plan, q0_c, q0_p)?;
    let dt = plan.calibration.cell.control_period_s;
    let frames_in_run = (ticks as f64 * dt * plan.vision.camera_rate_hz).ceil();
    let n_vision = if frames_in_run.is_finite() {
        (frames_in_run as usize).clamp(VISION_SAMPLES.0, VISION_SAMPLES.1)
    } else {
        VISION_SAMPLES.0
    };
    let mut vision_t = Vec::with_capacity(n_vision);
    let mut corrections = 0;
    for i in 0..n_vision {
        let (d, ok) = vb.sample(i);
        vision_t.push(d);
        corrections += usize::from(ok);
    }
    Ok(BenchReport {
        cycle_budget_us: cycle_us.unwrap_or(dt * 1e6),
        tick_us: Percentiles::of(&tick_t, 1e-6),
        qp_us: Percentiles::of(&qp_t, 1e-6).into(),
        vision_ms: Percentiles::of(&vision_t, 1e-3).into(),
        ticks,
        plan: plan_ref,
        vision_frames: n_vision,
        vision_corrections: corrections,
        loop_stats: stats,
    })
}

/// The human table and the verdict against the cycle budget.
pub fn render_text(r: &BenchReport) -> String {
    let b = r.cycle_budget_us;
    let pct = |v: f64| {
        if b > 0.0 {
            100.0 * v / b
        } else {
            f64::INFINITY
        }
    };
    let mut s = format!(
        "softcut bench: {} ({} ticks, control period {:.0} us)\n",
        r.plan.file, r.ticks, b
    );
    s += &format!(
        "{:<14}{:>10}{:>10}{:>10}{:>10}\n",
        "", "p50", "p99", "p99.9", "max"
    );
    let t = &r.tick_us;
    s += &format!(
        "{:<14}{:>10.2}{:>10.2}{:>10.2}{:>10.2}\n",
        "tick (us)", t.p50, t.p99, t.p999, t.max
    );
    s += &format!(
        "{:<14}{:>10.2}{:>10.2}\n",
        "qp (us)", r.qp_us.p50, r.qp_us.p99
    );
    s += &format!(
        "{:<14}{:>10.2}{:>10.2}   ({} frames, {} corrections)\n",
        "vision (ms)", r.vision_ms.p50, r.vision_ms.p99, r.vision_frames, r.vision_corrections
    );
    s += &format!(
        "QP: {} fast-path, {} Clarabel ticks; {} supervisor reactions, {} restarts\n",
        r.loop_stats.qp_unconstrained,
        r.loop_stats.qp_clarabel,
        r.loop_stats.safety_events,
        r.loop_stats.restarts
    );
    let verdict = if t.max < b {
        "OK: every tick fits the cycle"
    } else if !too_slow(r) {
        "MARGINAL: 99.9 % of ticks fit the cycle, the slowest did not"
    } else {
        "TOO SLOW: more than 0.1 % of ticks overrun the cycle (exit 5)"
    };
    s += &format!(
        "verdict: {verdict} (p99.9 = {:.1} %, max = {:.1} % of {:.0} us)\n",
        pct(t.p999),
        pct(t.max),
        b
    );
    let vision_us = r.vision_ms.p99 * 1e3;
    if vision_us + t.p99 >= b {
        s += &format!(
            "vision: p99 {:.2} ms per frame is {:.1} cycles: a frame tick overruns the cycle \
             unless the pipeline runs off the control thread\n",
            r.vision_ms.p99,
            vision_us / b.max(f64::MIN_POSITIVE)
        );
    } else {
        s += "vision: a frame tick (pipeline + tick, p99) fits the cycle\n";
    }
    s
}

pub fn run(args: &BenchArgs) -> u8 {
    let plan_path = match &args.plan {
        Some(p) => p.clone(),
        None => match super::paths::project_file(super::paths::BENCH_DEFAULT_PLAN) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("error: bench: {e}");
                return exit::USAGE;
            }
        },
    };
    let plan = match super::load_plan(&plan_path) {
        Ok(p) => p,
        Err(code) => return code,
    };
    super::progress::note(format!(
        "softcut bench: timing {} ticks of {} ...",
        args.ticks,
        plan_path.display()
    ));
    let report = match measure(
        &plan,
        super::plan_ref(&plan_path),
        args.ticks,
        args.cycle_us,
    ) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return e.exit_code();
        }
    };
    match args.format {
        Format::Json => match serde_json::to_string_pretty(&report) {
            Ok(s) => println!("{s}"),
            Err(e) => {
                eprintln!("error: cannot serialise the result: {e}");
                return exit::USAGE;
            }
        },
        Format::Text => print!("{}", render_text(&report)),
    }
    if too_slow(&report) {
        exit::TOO_SLOW
    } else {
        exit::OK
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn foam() -> Plan {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml");
        crate::plan::load(&path).expect("example plan loads")
    }

    #[test]
    fn nearest_rank_percentiles_by_hand() {
        // 1, 2, ..., 1000 us: p50 = 500th, p99 = 990th, p99.9 = 999th sample, max 1000.
        let d: Vec<Duration> = (1..=1000).rev().map(Duration::from_micros).collect();
        let p = Percentiles::of(&d, 1e-6);
        assert!((p.p50 - 500.0).abs() < 1e-9);
        assert!((p.p99 - 990.0).abs() < 1e-9);
        assert!((p.p999 - 999.0).abs() < 1e-9);
        assert!((p.max - 1000.0).abs() < 1e-9);
        // Three samples: ceil(0.5 * 3) = 2nd, ceil(0.99 * 3) = 3rd.
        let v = [1.0, 2.0, 7.0];
        assert_eq!(percentile(&v, 0.5), 2.0);
        assert_eq!(percentile(&v, 0.99), 7.0);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&[], 0.5), 0.0);
    }

    /// The QP problem rebuilt outside the controller (J_O from the chain, V* from the terms,
    /// the previous command) is the one the controller solved: a separate QP fed the same
    /// problems in the same order returns the controller's joint velocity command exactly.
    /// The perfect plant feeds each command back as the next measured joint state.
    #[test]
    fn rebuilt_qp_reproduces_the_controllers_command() {
        let plan = foam();
        let mut cl = ClosedLoop::new(&plan).expect("closed loop");
        let mut qp = cl.velocity_qp().expect("qp");
        let mut compared = 0;
        let mut prev: Option<Step> = None;
        for _ in 0..3000 {
            let step = cl.step();
            if let Some(p) = &prev {
                if !p.restarted {
                    assert_eq!(step.input.cutter.q, p.output.cutter.q_cmd);
                    assert_eq!(step.input.cutter.qdot, p.output.cutter.qdot_cmd);
                    assert!((step.input.t_s - p.input.t_s - 1e-3).abs() < 1e-12);
                }
            }
            if let Some(input) = &step.qp_input {
                let sol = qp.solve(input).expect("controller's QP solved");
                if step.output.safety.is_none() && step.output.finished.is_none() {
                    let d = (sol.qdot - step.output.cutter.qdot_cmd).amax();
                    assert!(d <= 1e-12, "tick at t = {}: |dqdot| = {d}", step.input.t_s);
                    compared += 1;
                }
            }
            prev = Some(step);
        }
        assert!(compared > 2500, "only {compared} ticks compared");
    }

    /// The loop is a real trajectory, not a standstill: the perfect plant follows the desired
    /// tool point within a millimetre, and the tool travels from the approach pose towards the
    /// curve start (at the travel speed of the plan, at most).
    #[test]
    fn closed_loop_tracks_the_plan() {
        let plan = foam();
        let mut cl = ClosedLoop::new(&plan).expect("closed loop");
        let mut first: Option<[f64; 3]> = None;
        let mut last = [0.0; 3];
        let mut worst: f64 = 0.0;
        let n = 2000;
        for k in 0..n {
            let s = cl.step();
            assert!(s.output.safety.is_none(), "safety: {:?}", s.output.safety);
            let t = &s.output.terms;
            if k > 100 {
                let e: f64 = (0..3)
                    .map(|i| (t.p_OT[i] - t.p_OT_desired[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                worst = worst.max(e);
            }
            first.get_or_insert(t.p_OT);
            last = t.p_OT;
        }
        let f = first.expect("ticks ran");
        let moved = (0..3).map(|i| (last[i] - f[i]).powi(2)).sum::<f64>().sqrt();
        let v_max = plan.passages.travel_speed_m_s.max(plan.passages.feed_m_s);
        assert!(worst < 1e-3, "tracking error {worst} m");
        assert!(moved > 1e-3, "the tool moved only {moved} m");
        assert!(moved <= v_max * n as f64 * 1e-3 * 1.05, "moved {moved} m");
    }
}
