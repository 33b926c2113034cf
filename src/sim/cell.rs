//! [`SimCell`]: the simulated cell behind the `crate::cell::Cell` interface.
//!
//! Each `command` advances the cell by one control period:
//! 1. the cutter's joints move through their first-order lag towards `q_cmd` ([`super::arm`]);
//! 2. the puller applies its impedance command at the grasp and yields the pull ratio;
//! 3. the block's lateral deformation follows the pull and the separated fraction
//!    ([`super::deformation`]), giving the real material frame M in W;
//! 4. the blade pose X_MT = X_WM^-1 X_WT(q) and its velocity relative to M (finite difference over
//!    the period, in T) drive the material ([`super::material`]);
//! 5. the force sensor samples the contact wrench when due ([`super::sensor`]);
//! 6. the camera producer (if set and enabled) renders a frame when due, from
//!    [`SimCell::camera_pose_W`] and [`SimCell::dots_W`] as they were the world's camera latency
//!    earlier (the image is exposed before the time it is stamped with).
//!
//! The cell is built from a [`World`] (`super::mismatch`): the cell as it really is, which may
//! differ from the plan's calibrations (hand-eye, intrinsics, joint zeros, the blade's mounting,
//! the sensor's bias and its drift, the camera's latency). [`SimCell::new`] is the ideal cell.
//!
//! `measure` returns the state after the last command (the first one at t = 0 with a sensor sample
//! taken at construction). The puller's joints are held at `q0_puller` (Cartesian-only model).
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Point3, Vector3};

use super::arm::{LaggedArm, Puller};
use super::camera::BladePlate;
use super::deformation::Deformation;
use super::material::{ContactState, Material};
use super::mismatch::World;
use super::sensor::ForceSensor;
use super::{invalid, non_negative, positive, SimError, SimOptions};
use crate::cell::{
    CameraFrame, Cell, CellError, CutterCommand, GrayImage, JointState, Joints, MaterialTruth,
    Measurements, PullerCommand, WrenchSample,
};
use crate::kinematics::Chain;
use crate::plan::model::{Plan, DOF};

/// What the real camera sees at one exposure: its pose, the dots and the blade, all in W.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraView {
    /// Pose of the (real) camera in W.
    pub X_WC: Isometry3<f64>,
    /// Centres of the marker dots in W (on the real, deformed block).
    pub dots_W: Vec<Point3<f64>>,
    /// The blade's plate where it really is.
    pub blade: BladePlate,
}

/// Renders a camera image of one exposure.
pub type CameraProducer = Box<dyn FnMut(&CameraView) -> GrayImage + Send>;

/// Ground truth of a simulated run, for the dry-run summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTruth {
    /// What the material did (also what the loop reads through `Cell::material_truth`).
    pub material: MaterialTruth,
    /// Current lateral shift of the block by the pull (m).
    pub deformation_shift_m: f64,
    /// Current pull ratio |f_p applied along the nominal pull| / |f_p nominal|.
    pub pull_ratio: f64,
    /// Current contact.
    pub contact: ContactState,
}

/// The simulated cell.
pub struct SimCell {
    opts: SimOptions,
    dt: f64,
    t_s: f64,
    cutter_chain: Chain<DOF>,
    cutter: LaggedArm,
    puller: Puller,
    X_OG: Isometry3<f64>,
    X_FC: Isometry3<f64>,
    material: Material,
    deformation: Deformation,
    sensor: ForceSensor,
    camera: Option<CameraProducer>,
    camera_period_s: f64,
    next_frame_t: f64,
    pending_frame: Option<CameraFrame>,
    p_MT_prev: Vector3<f64>,
    pull_ratio: f64,
    /// Drift of the sensor's bias from t = 0, in S (per s).
    bias_drift_S_per_s: nalgebra::Vector6<f64>,
    /// The camera latency in control periods, and the camera pose and material frame of the
    /// last that many ticks (oldest first), to expose a frame at its past.
    latency_ticks: usize,
    /// (X_WC, X_WM, X_WT) of the last ticks, for the camera's latency.
    past_views: std::collections::VecDeque<(Isometry3<f64>, Isometry3<f64>, Isometry3<f64>)>,
    /// The blade's thickness (the plan's material), for the camera's view of the plate.
    blade_thickness_m: f64,
}

fn finite_joints(q: &Joints) -> bool {
    q.iter().all(|v| v.is_finite())
}

impl SimCell {
    /// Builds the ideal simulated cell for `plan` (exactly its calibrations) with the arms at
    /// rest at `q0_cutter`, `q0_puller`.
    pub fn new(
        plan: &Plan,
        opts: SimOptions,
        q0_cutter: Joints,
        q0_puller: Joints,
    ) -> Result<SimCell, SimError> {
        Self::in_world(plan, &World::ideal(plan), opts, q0_cutter, q0_puller)
    }

    /// Builds the simulated cell of `plan` as `world` says the cell really is (its calibrations
    /// replace the plan's; the plan gives the block, the material and the pull), with the arms at
    /// rest at `q0_cutter`, `q0_puller` (the joints as their encoders read them).
    pub fn in_world(
        plan: &Plan,
        world: &World,
        opts: SimOptions,
        q0_cutter: Joints,
        q0_puller: Joints,
    ) -> Result<SimCell, SimError> {
        if !finite_joints(&q0_cutter) || !finite_joints(&q0_puller) {
            return Err(invalid("q0", "initial joints must be finite"));
        }
        if !world.bias_drift_S_per_s.iter().all(|v| v.is_finite()) {
            return Err(invalid("world.bias_drift_S_per_s", "must be finite"));
        }
        let latency = non_negative("world.camera_latency_s", world.camera_latency_s)?;
        non_negative("blade_width_m", opts.blade_width_m)?;
        let cal = &world.calibration;
        let dt = positive("cell.control_period_s", cal.cell.control_period_s)?;
        let lag = non_negative("cell.joint_lag_s", cal.cell.joint_lag_s)?;
        let camera_rate = positive("vision.camera_rate_hz", plan.vision.camera_rate_hz)?;
        let latency_ticks = (latency / dt).round();
        if latency_ticks > 1.0e4 {
            return Err(invalid(
                "world.camera_latency_s",
                format!("{latency} s is more than 10^4 control periods"),
            ));
        }
        let cutter_chain =
            Chain::<DOF>::new(&cal.cutter, cal.cell.X_WB_cutter, cal.cell.X_FT_cutter).map_err(
                |e| SimError::Kinematics {
                    arm: "cutter",
                    message: e.to_string(),
                },
            )?;
        // The real material: the plan's, with the world's stiffness.
        let factor = world.material_stiffness_factor;
        if !(factor.is_finite() && factor > 0.0) {
            return Err(invalid(
                "world.material_stiffness_factor",
                "must be finite and > 0",
            ));
        }
        let mut real = plan.clone();
        real.object.material.stiffness_n_per_m2 *= factor;
        let material = Material::new(
            &real,
            opts.blade_length_m,
            opts.deformation_min_engaged_m,
            opts.grid_ds_m,
            opts.grid_dz_m,
            opts.self_tearing_ligament_m,
        )?;
        let deformation = Deformation::new(plan, material.curve(), opts.deformation_lag_s)?;
        let sensor = ForceSensor::new(
            &cal.force_sensor,
            &cal.cell.X_FT_cutter,
            opts.seed,
            opts.torque_noise_lever_m,
        )?;
        let f_nom_O = Vector3::new(
            plan.pull.wrench_O[0],
            plan.pull.wrench_O[1],
            plan.pull.wrench_O[2],
        );
        let puller = Puller::new(
            cal.cell.X_WB_puller,
            q0_puller,
            plan.object.X_WO.rotation * f_nom_O,
            plan.object.material.pull_reference(f_nom_O.norm()),
            opts.pull,
        );
        let mut cell = SimCell {
            dt,
            t_s: 0.0,
            cutter: LaggedArm::new(q0_cutter, lag),
            puller,
            X_OG: plan.pull.X_OG,
            X_FC: cal.camera.X_FC,
            material,
            deformation,
            sensor,
            camera: None,
            camera_period_s: 1.0 / camera_rate,
            next_frame_t: 0.0,
            pending_frame: None,
            p_MT_prev: Vector3::zeros(),
            pull_ratio: 0.0,
            bias_drift_S_per_s: world.bias_drift_S_per_s,
            latency_ticks: latency_ticks as usize,
            past_views: std::collections::VecDeque::new(),
            blade_thickness_m: plan.object.material.blade_thickness_m,
            cutter_chain,
            opts,
        };
        let X_MT = cell.X_MT();
        if !X_MT.translation.vector.iter().all(|v| v.is_finite()) {
            return Err(invalid("q0_cutter", "tool pose is not finite"));
        }
        cell.p_MT_prev = X_MT.translation.vector;
        let contact = cell.material.step(&X_MT, &Vector3::zeros(), 0.0);
        if cell.opts.force_sensor {
            let R_WT = cell.cutter_chain.fk(&cell.cutter.q()).rotation;
            cell.sensor.tick(0.0, &contact.wrench_T, &R_WT);
        }
        Ok(cell)
    }

    /// Plugs in the camera renderer, called at `vision.camera_rate_hz` when `SimOptions::camera`.
    pub fn set_camera(&mut self, producer: CameraProducer) {
        self.camera = Some(producer);
    }

    /// Pose of the real tool frame T in the real material frame M: where the blade really is
    /// (truth; the controller knows only its calibrated estimate).
    pub fn X_MT(&self) -> Isometry3<f64> {
        self.deformation.X_WM().inverse() * self.cutter_chain.fk(&self.cutter.q())
    }

    /// Pose of the camera C in W (`X_WF(q) X_FC`).
    pub fn camera_pose_W(&self) -> Isometry3<f64> {
        self.cutter_chain.flange(&self.cutter.q()) * self.X_FC
    }

    /// Centres of the marker dots in W, where the real (placed, deformed) block carries them.
    pub fn dots_W(&self) -> Vec<Point3<f64>> {
        self.deformation.dots_W()
    }

    /// Pose of the real material frame M in W (truth, for plots).
    pub fn X_WM(&self) -> Isometry3<f64> {
        self.deformation.X_WM()
    }

    /// Cell time (s).
    pub fn t_s(&self) -> f64 {
        self.t_s
    }

    /// The ground truth for the run summary.
    pub fn truth(&self) -> SimTruth {
        let (rms, max) = self.material.deviation();
        SimTruth {
            material: MaterialTruth {
                t_s: self.t_s,
                separated: self.material.separated(),
                global_deformation_events: self.material.deformation_events(),
                cut_deviation_rms_mm: rms * 1e3,
                cut_deviation_max_mm: max * 1e3,
                peak_resistive_force_n: self.material.peak_resistive_force(),
                peak_friction_force_n: self.material.peak_friction_force(),
                mean_friction_force_n: self.material.mean_friction_force(),
                reached_s_m: self.material.reached_s(),
            },
            deformation_shift_m: self.deformation.shift(),
            pull_ratio: self.pull_ratio,
            contact: self.material.contact(),
        }
    }

    /// The wrench the block exerts on the puller's hooks, in G: the reaction to the force the
    /// puller applies (quasi-static; no moments in this model).
    fn puller_wrench_G(&self) -> WrenchSample {
        let X_WG = self.deformation.X_WP() * self.X_OG;
        let f_G = X_WG.rotation.inverse() * (-self.puller.applied_W());
        WrenchSample {
            t_s: self.t_s,
            wrench_S: nalgebra::Vector6::new(f_G.x, f_G.y, f_G.z, 0.0, 0.0, 0.0),
        }
    }

    /// The area of the face-to-face cut surface not cut yet (mm^2), for summary.json.
    pub fn uncut_area_mm2(&self) -> f64 {
        self.material.uncut_area() * 1e6
    }

    /// The area cut beside the surface that goes farthest (mm^2), for summary.json.
    pub fn side_cut_area_mm2(&self) -> f64 {
        self.material.side_cut_area() * 1e6
    }

    /// The most a marker dot moved with its side of the opened cut (mm), for summary.json.
    pub fn marker_opening_max_mm(&self) -> f64 {
        self.deformation.opening_max() * 1e3
    }

    /// The material (crack fronts, toughness), read-only.
    pub fn material(&self) -> &Material {
        &self.material
    }
}

fn command_error(message: String) -> CellError {
    CellError::Device {
        device: "sim",
        message,
    }
}

impl Cell for SimCell {
    fn measure(&mut self) -> Result<Measurements, CellError> {
        Ok(Measurements {
            t_s: self.t_s,
            cutter: JointState {
                t_s: self.t_s,
                q: self.cutter.q(),
                qdot: self.cutter.qdot(),
            },
            puller: JointState {
                t_s: self.t_s,
                q: self.puller.q(),
                qdot: Joints::zeros(),
            },
            wrench: if self.opts.force_sensor {
                self.sensor.latest().map(|mut w| {
                    w.wrench_S += self.bias_drift_S_per_s * w.t_s;
                    w
                })
            } else {
                None
            },
            puller_wrench: Some(self.puller_wrench_G()),
            frame: self.pending_frame.take(),
        })
    }

    fn command(&mut self, cutter: &CutterCommand, puller: &PullerCommand) -> Result<(), CellError> {
        if !finite_joints(&cutter.q_cmd) {
            return Err(command_error("non-finite cutter joint command".into()));
        }
        let puller_finite = puller.X_BG.translation.vector.iter().all(|v| v.is_finite())
            && puller.X_BG.rotation.coords.iter().all(|v| v.is_finite())
            && puller.stiffness.iter().all(|v| v.is_finite())
            && puller.wrench_B.iter().all(|v| v.is_finite());
        if !puller_finite {
            return Err(command_error("non-finite puller command".into()));
        }
        self.cutter.step(&cutter.q_cmd, self.dt);
        self.t_s += self.dt;
        let X_WG = self.deformation.X_WP() * self.X_OG;
        self.pull_ratio = self.puller.step(puller, &X_WG);
        self.deformation
            .update(self.pull_ratio, self.material.separated_fraction(), self.dt);
        // The real tool and flange from one pass down the real chain.
        let (X_WT, X_WF) = self.cutter_chain.tool_and_flange(&self.cutter.q());
        let X_MT = self.deformation.X_WM().inverse() * X_WT;
        let p_MT = X_MT.translation.vector;
        if !p_MT.iter().all(|v| v.is_finite()) {
            return Err(command_error("tool pose became non-finite".into()));
        }
        let v_T = X_MT.rotation.inverse() * ((p_MT - self.p_MT_prev) / self.dt);
        self.p_MT_prev = p_MT;
        let contact = self.material.step(&X_MT, &v_T, self.puller.pulling_n());
        if self.opts.force_sensor {
            self.sensor
                .tick(self.t_s, &contact.wrench_T, &X_WT.rotation);
        }
        if self.opts.camera && self.latency_ticks > 0 {
            self.past_views
                .push_back((X_WF * self.X_FC, self.deformation.X_WM(), X_WT));
            while self.past_views.len() > self.latency_ticks + 1 {
                self.past_views.pop_front();
            }
        }
        let frame_due = self.t_s + 1e-12 >= self.next_frame_t;
        if frame_due {
            // The dots beside the cut move with their side as the pull opens it (at the camera's
            // rate, also when no camera looks).
            self.deformation
                .open(&self.material, self.puller.pulling_n());
        }
        if self.opts.camera && frame_due {
            // Exposed the latency ago (the oldest view kept; the first frames of a run see the
            // earliest state there is).
            let (X_WC, dots_W, X_WT) = match self.past_views.front() {
                Some((X_WC, X_WM, X_WT)) => (*X_WC, self.deformation.dots_in(X_WM), *X_WT),
                None => (
                    self.camera_pose_W(),
                    self.deformation.dots_W(),
                    self.cutter_chain.fk(&self.cutter.q()),
                ),
            };
            let view = CameraView {
                X_WC,
                dots_W,
                blade: BladePlate {
                    X_WT,
                    length_m: self.opts.blade_length_m,
                    width_m: self.opts.blade_width_m,
                    thickness_m: self.blade_thickness_m,
                },
            };
            if let Some(producer) = self.camera.as_mut() {
                self.pending_frame = Some(CameraFrame {
                    t_s: self.t_s,
                    image: producer(&view),
                });
            }
        }
        if frame_due {
            while self.next_frame_t <= self.t_s + 1e-12 {
                self.next_frame_t += self.camera_period_s;
            }
        }
        Ok(())
    }

    fn stop(&mut self) -> Result<(), CellError> {
        self.cutter.hold();
        Ok(())
    }

    fn material_truth(&self) -> Option<MaterialTruth> {
        Some(self.truth().material)
    }

    fn tool_truth(&self) -> Option<Isometry3<f64>> {
        Some(self.X_MT())
    }

    fn block_truth(&self) -> Option<Isometry3<f64>> {
        Some(self.deformation.X_WM())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::Cell;
    use crate::sim::tests::test_plan;
    use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector6};

    /// A plan whose block is placed so that the cutter's tool at q0 sits at (x0, 0.1, h - depth)
    /// in O with the frame of eqs. 11-15 (theta = 0), and the cutter q0.
    fn plan_around_tool(x0: f64, depth: f64) -> (Plan, Joints) {
        let mut plan = test_plan();
        let q0 = Joints::from_column_slice(&[0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0]);
        let chain = Chain::<DOF>::new(
            &plan.calibration.cutter,
            plan.calibration.cell.X_WB_cutter,
            plan.calibration.cell.X_FT_cutter,
        )
        .unwrap();
        let R_OT = Rotation3::from_matrix_unchecked(Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        ));
        let X_OT = Isometry3::from_parts(
            Translation3::new(x0, 0.1, plan.object.size.z - depth),
            UnitQuaternion::from_rotation_matrix(&R_OT),
        );
        plan.object.X_WO = chain.fk(&q0) * X_OT.inverse();
        (plan, q0)
    }

    /// Drives the tool along x_T at v (and along z_T at vz) by resolved-rate joint commands.
    fn drive(cell: &mut SimCell, plan: &Plan, v: f64, vz: f64, ticks: usize) -> Vec<Measurements> {
        let chain = Chain::<DOF>::new(
            &plan.calibration.cutter,
            plan.calibration.cell.X_WB_cutter,
            plan.calibration.cell.X_FT_cutter,
        )
        .unwrap();
        let dt = plan.calibration.cell.control_period_s;
        let mut q_cmd = cell.measure().unwrap().cutter.q;
        let puller = PullerCommand {
            X_BG: plan.calibration.cell.X_WB_puller.inverse() * plan.object.X_WO * plan.pull.X_OG,
            stiffness: plan.pull.stiffness,
            damping: Vector6::from_element(0.7),
            wrench_B: {
                let R_BO = plan.calibration.cell.X_WB_puller.rotation.inverse()
                    * plan.object.X_WO.rotation;
                let f = R_BO
                    * Vector3::new(
                        plan.pull.wrench_O[0],
                        plan.pull.wrench_O[1],
                        plan.pull.wrench_O[2],
                    );
                Vector6::new(f.x, f.y, f.z, 0.0, 0.0, 0.0)
            },
        };
        let mut out = Vec::with_capacity(ticks);
        for _ in 0..ticks {
            let (X_WT, J) = chain.fk_jacobian(&q_cmd);
            let v_W = X_WT.rotation * Vector3::new(v, 0.0, vz);
            let V = Vector6::new(v_W.x, v_W.y, v_W.z, 0.0, 0.0, 0.0);
            let qdot = J.pseudo_inverse(1e-9).unwrap() * V;
            q_cmd += qdot * dt;
            cell.command(
                &CutterCommand {
                    q_cmd,
                    qdot_cmd: qdot,
                },
                &puller,
            )
            .unwrap();
            out.push(cell.measure().unwrap());
        }
        out
    }

    #[test]
    fn cutting_through_the_joints_gives_the_press_slice_force_at_the_sensor() {
        let (plan, q0) = plan_around_tool(0.0, 0.030);
        let opts = SimOptions {
            pull: false,
            ..SimOptions::default()
        };
        let mut cell = SimCell::new(&plan, opts, q0, Joints::zeros()).unwrap();
        // 2 s at 10 mm/s with a slice of 5 mm/s (xi = 0.5), rising from 30 mm to 20 mm deep:
        // steady F_x = R w / 1.25 + friction.
        let ms = drive(&mut cell, &plan, 0.01, -0.005, 2000);
        let truth = cell.truth();
        let R = plan.object.material.toughness_n_per_m;
        let mat = &plan.object.material;
        let w = truth.contact.w_m;
        assert!(
            (truth.contact.xi - 0.5).abs() < 0.02,
            "xi {}",
            truth.contact.xi
        );
        let press = R * w / 1.25;
        assert!(
            (truth.contact.f_press_n - press).abs() < 0.05 * press,
            "{truth:?} press {press}"
        );
        // Friction over the edge in contact (no pull), along -v in the blade plane.
        let fric = 2.0 * mat.contact_length_m * mat.friction_shear_pa * truth.contact.contact_m;
        assert!((truth.contact.f_friction_n - fric).abs() < 0.02 * fric + 1e-6);
        // The sensor's reading, brought back to T without bias, averages to the truth.
        let X_FT = plan.calibration.cell.X_FT_cutter;
        let X_TS = X_FT.inverse() * plan.calibration.force_sensor.X_FS;
        let last: Vec<_> = ms[1900..].iter().filter_map(|m| m.wrench).collect();
        let mean_fx_T: f64 = last
            .iter()
            .map(|s| {
                let f_S = Vector3::new(s.wrench_S[0], s.wrench_S[1], s.wrench_S[2])
                    - Vector3::new(0.2, -0.1, 0.3);
                (X_TS.rotation * f_S).x
            })
            .sum::<f64>()
            / last.len() as f64;
        assert!(
            (mean_fx_T - truth.contact.wrench_T.x).abs() < 0.05 * truth.contact.wrench_T.x.abs(),
            "sensor {mean_fx_T} vs truth {}",
            truth.contact.wrench_T.x
        );
        assert!(
            truth.contact.wrench_T.x < 0.0,
            "material resists the feed: f_x < 0"
        );
        assert!((w - 0.020).abs() < 1.5e-3, "w {w}");
        // The front reached about 20 mm - R/(1.25 k_sharp) in the engaged rows (a sharp crack:
        // the rows were entered through their free face at the start).
        let d_c = R
            / (1.25 * mat.stiffness_n_per_m2 * crate::sim::material::PROPAGATION_STIFFNESS_FACTOR);
        let top_row = cell.material().fronts().len() - 1;
        assert!((cell.material().fronts()[top_row] - (0.02 - d_c)).abs() < 2e-4);
        assert!(!truth.material.separated);
    }

    #[test]
    fn same_seed_same_run_and_other_seed_other_noise() {
        let (plan, q0) = plan_around_tool(0.0, 0.010);
        let run = |seed: u64| {
            let opts = SimOptions {
                seed,
                ..SimOptions::default()
            };
            let mut cell = SimCell::new(&plan, opts, q0, Joints::zeros()).unwrap();
            let ms = drive(&mut cell, &plan, 0.01, 0.0, 500);
            (ms, cell.truth())
        };
        let (a, ta) = run(3);
        let (b, tb) = run(3);
        let (c, _) = run(4);
        assert_eq!(a, b);
        assert_eq!(ta, tb);
        assert_ne!(
            a.last().unwrap().wrench.unwrap().wrench_S,
            c.last().unwrap().wrench.unwrap().wrench_S
        );
    }

    #[test]
    fn pull_shifts_the_dots_and_camera_frames_arrive_at_the_camera_rate() {
        let (mut plan, q0) = plan_around_tool(-0.02, -0.02);
        plan.object.material.pull_deformation_m = 0.004;
        let mut cell = SimCell::new(&plan, SimOptions::default(), q0, Joints::zeros()).unwrap();
        let dots0 = cell.dots_W();
        let calls = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let c2 = calls.clone();
        cell.set_camera(Box::new(move |view| {
            c2.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            GrayImage {
                width: 1,
                height: 1,
                data: vec![view.dots_W.len().min(255) as u8],
            }
        }));
        let ms = drive(&mut cell, &plan, 0.0, 0.0, 2000);
        let frames = ms[..1990].iter().filter(|m| m.frame.is_some()).count();
        // 30 Hz: frames at t = 1 ms (first tick), then every 1/30 s: 1 + 59 before t = 1.99 s.
        assert_eq!(frames, 60);
        let all_frames = ms.iter().filter(|m| m.frame.is_some()).count();
        assert_eq!(calls.load(std::sync::atomic::Ordering::SeqCst), all_frames);
        // Full nominal pull for 2 s (10 lag constants), nothing cut: 4 mm along y of O.
        let truth = cell.truth();
        assert!(
            (truth.pull_ratio - 1.0).abs() < 1e-9,
            "ratio {}",
            truth.pull_ratio
        );
        let y_O = plan.object.X_WO.rotation * Vector3::y();
        let shift = (cell.dots_W()[5] - dots0[5]).dot(&y_O);
        assert!((shift - 0.004).abs() < 1e-6, "shift {shift}");
        // The camera sits at X_WF X_FC.
        let X_WF = Chain::<DOF>::new(
            &plan.calibration.cutter,
            plan.calibration.cell.X_WB_cutter,
            plan.calibration.cell.X_FT_cutter,
        )
        .unwrap()
        .flange(&cell.measure().unwrap().cutter.q);
        let d = (X_WF * plan.calibration.camera.X_FC).translation.vector
            - cell.camera_pose_W().translation.vector;
        assert!(d.norm() < 1e-12);
    }

    #[test]
    fn a_misplaced_block_shows_as_deviation_of_a_blade_on_the_planned_curve() {
        let (mut plan, q0) = plan_around_tool(0.0, 0.010);
        plan.object.material.placement_error.dy_m = 0.003;
        let opts = SimOptions {
            pull: false,
            ..SimOptions::default()
        };
        let mut cell = SimCell::new(&plan, opts, q0, Joints::zeros()).unwrap();
        // The blade follows y = 0.1 in O; the real block sits 3 mm further along +y, so in M the
        // blade cuts 3 mm on the -y (right) side of the curve.
        drive(&mut cell, &plan, 0.01, -0.005, 2000);
        let t = cell.truth();
        assert!(
            (t.material.cut_deviation_rms_mm - 3.0).abs() < 1e-3,
            "{t:?}"
        );
        assert!((t.material.cut_deviation_max_mm - 3.0).abs() < 1e-3);
    }

    #[test]
    fn a_blade_mounted_off_its_calibration_cuts_where_the_real_blade_is() {
        // The controller's kinematics (the plan's X_FT) put the tip on the curve; the real blade
        // sits 0.4 mm further along y_T = -y_O (theta = 0), so it cuts 0.4 mm right of the curve.
        let (plan, q0) = plan_around_tool(0.0, 0.010);
        let mut world = World::ideal(&plan);
        world.calibration.cell.X_FT_cutter *= Isometry3::translation(0.0, 0.4e-3, 0.0);
        let opts = SimOptions {
            pull: false,
            ..SimOptions::default()
        };
        let mut cell = SimCell::in_world(&plan, &world, opts.clone(), q0, Joints::zeros()).unwrap();
        drive(&mut cell, &plan, 0.01, -0.005, 2000);
        let t = cell.truth();
        assert!(
            (t.material.cut_deviation_rms_mm - 0.4).abs() < 1e-3,
            "{t:?}"
        );
        assert!((t.material.cut_deviation_max_mm - 0.4).abs() < 1e-3);
        // The ideal cell of the same plan cuts on the curve.
        let mut ideal = SimCell::new(&plan, opts, q0, Joints::zeros()).unwrap();
        drive(&mut ideal, &plan, 0.01, -0.005, 2000);
        assert!(ideal.truth().material.cut_deviation_rms_mm < 1e-3);
    }

    #[test]
    fn the_simulated_material_is_as_stiff_as_the_world_not_the_plan() {
        let (plan, q0) = plan_around_tool(0.0, -0.020);
        let k = plan.object.material.stiffness_n_per_m2;
        let mut world = World::ideal(&plan);
        world.material_stiffness_factor = 0.9;
        let cell =
            SimCell::in_world(&plan, &world, SimOptions::default(), q0, Joints::zeros()).unwrap();
        assert!((cell.material().stiffness() - 0.9 * k).abs() < 1e-9 * k);
        let ideal = SimCell::new(&plan, SimOptions::default(), q0, Joints::zeros()).unwrap();
        assert_eq!(ideal.material().stiffness(), k);
        for bad in [0.0, -1.0, f64::NAN] {
            world.material_stiffness_factor = bad;
            assert!(
                SimCell::in_world(&plan, &world, SimOptions::default(), q0, Joints::zeros())
                    .is_err()
            );
        }
    }

    #[test]
    fn the_sensor_reads_the_real_bias_and_its_drift() {
        // Blade 20 mm above the top: no contact, the reading is the bias alone (noise off).
        let (plan, q0) = plan_around_tool(0.0, -0.020);
        let mut world = World::ideal(&plan);
        world.calibration.force_sensor.noise_n = 0.0;
        world.calibration.force_sensor.bias[0] += 0.1;
        world.bias_drift_S_per_s[0] = 0.01;
        world.bias_drift_S_per_s[5] = -0.002;
        let mut cell =
            SimCell::in_world(&plan, &world, SimOptions::default(), q0, Joints::zeros()).unwrap();
        let ms = drive(&mut cell, &plan, 0.0, 0.0, 2000);
        let w = ms.last().unwrap().wrench.unwrap();
        let b = plan.calibration.force_sensor.bias;
        assert!((w.wrench_S[0] - (b[0] + 0.1 + 0.01 * w.t_s)).abs() < 1e-12);
        assert!((w.wrench_S[5] - (b[5] - 0.002 * w.t_s)).abs() < 1e-12);
        assert!((w.wrench_S[1] - b[1]).abs() < 1e-12);
        assert!(w.t_s > 1.99);
        // A real tool heavier than its calibration (the mismatch draws one): the sensor reads
        // the real weight, mg in magnitude whatever the orientation.
        world.calibration.force_sensor.tool_mass_kg = 0.2;
        let mut heavy =
            SimCell::in_world(&plan, &world, SimOptions::default(), q0, Joints::zeros()).unwrap();
        let mh = drive(&mut heavy, &plan, 0.0, 0.0, 2000);
        let wh = mh.last().unwrap().wrench.unwrap();
        let df = (wh.wrench_S - w.wrench_S).fixed_rows::<3>(0).norm();
        assert!(
            (df - 0.2 * crate::tool_weight::STANDARD_GRAVITY).abs() < 1e-9,
            "{df}"
        );
    }

    #[test]
    fn a_late_camera_shows_the_world_as_it_was_its_latency_ago() {
        let (plan, q0) = plan_around_tool(-0.02, -0.02);
        let mut world = World::ideal(&plan);
        world.camera_latency_s = 0.007;
        // Hand-eye off by 1 mm along x_C: the real camera pose is the flange's times the real X_FC.
        world.calibration.camera.X_FC *= Isometry3::translation(1e-3, 0.0, 0.0);
        let mut cell =
            SimCell::in_world(&plan, &world, SimOptions::default(), q0, Joints::zeros()).unwrap();
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let s2 = seen.clone();
        cell.set_camera(Box::new(move |view| {
            s2.lock().unwrap().push(view.X_WC);
            GrayImage {
                width: 1,
                height: 1,
                data: vec![0],
            }
        }));
        // Moving at 10 mm/s, log the true camera pose after every tick.
        let chain = Chain::<DOF>::new(
            &world.calibration.cutter,
            world.calibration.cell.X_WB_cutter,
            world.calibration.cell.X_FT_cutter,
        )
        .unwrap();
        let mut poses = Vec::new();
        let mut frames = Vec::new();
        for k in 0..200 {
            let m = drive(&mut cell, &plan, 0.01, 0.0, 1).pop().unwrap();
            poses.push(chain.flange(&m.cutter.q) * world.calibration.camera.X_FC);
            if m.frame.is_some() {
                frames.push(k);
            }
        }
        let seen = seen.lock().unwrap();
        assert_eq!(seen.len(), frames.len());
        assert!(frames.len() >= 6);
        for (pose, &k) in seen.iter().zip(&frames).skip(1) {
            // The view of 7 ticks earlier, not the current one (the camera has moved since).
            let d = (pose.translation.vector - poses[k - 7].translation.vector).norm();
            assert!(d < 1e-12, "frame at tick {k}: {d}");
            let lag = (poses[k].translation.vector - pose.translation.vector).norm();
            assert!(lag > 5e-6, "lag {lag}");
        }
    }

    #[test]
    fn rejects_non_finite_commands_and_bad_plans() {
        let (plan, q0) = plan_around_tool(0.0, 0.01);
        let mut cell = SimCell::new(&plan, SimOptions::default(), q0, Joints::zeros()).unwrap();
        let mut q = q0;
        q[2] = f64::NAN;
        let puller = PullerCommand {
            X_BG: Isometry3::identity(),
            stiffness: Vector6::zeros(),
            damping: Vector6::zeros(),
            wrench_B: Vector6::zeros(),
        };
        let r = cell.command(
            &CutterCommand {
                q_cmd: q,
                qdot_cmd: Joints::zeros(),
            },
            &puller,
        );
        assert!(r.is_err());
        assert_eq!(
            cell.measure().unwrap().cutter.q,
            q0,
            "a rejected command does not move"
        );
        let mut bad = plan.clone();
        bad.object.material.stiffness_n_per_m2 = f64::NAN;
        assert!(SimCell::new(&bad, SimOptions::default(), q0, Joints::zeros()).is_err());
        let mut bad = plan.clone();
        bad.object.size.z = 1e9;
        assert!(SimCell::new(&bad, SimOptions::default(), q0, Joints::zeros()).is_err());
        let mut bad = plan;
        bad.calibration.cutter.joints.pop();
        assert!(matches!(
            SimCell::new(&bad, SimOptions::default(), q0, Joints::zeros()),
            Err(SimError::Kinematics { .. })
        ));
    }
}
