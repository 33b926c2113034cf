//! A sans-IO model of the KRC side of FRI, for tests and `softcut sim-cell`'s FRI peers.
//!
//! It is a *model* of the behaviour listed in notes/fri-lwr4.md ("Behaviour the remote side must
//! respect"), not KUKA's implementation: quality is graded from the answers missed over the last
//! 10 cycles (0: PERFECT, 1: OK, 2-3: BAD, more: UNACCEPTABLE; the KRC's real grading also uses
//! latency and jitter); the KRL program is modelled as "wait for PERFECT, friStart, CMD"; a quality
//! below OK, a joint step beyond `max_step_rad`, a mode's wrong flags or a non-mirroring answer in
//! monitor mode count as an interpolation error and drop (or keep) the model in MON. Tracking is
//! ideal: the measured position is the commanded one.
#![allow(non_snake_case)]

use super::{
    msr_template, CartFrame, CmdDatagram, ControlMode, FriError, FriState, Joints, MsrDatagram,
    Quality, RobotCommand, ALL_DRIVES_ON, MSR_SIZE,
};

/// Settings of the model.
#[derive(Debug, Clone, PartialEq)]
pub struct KrcModelConfig {
    pub control: ControlMode,
    /// desiredMsrSampleTime / desiredCmdSampleTime (s).
    pub cycle_s: f64,
    /// Cycles at PERFECT before the modelled KRL program calls friStart.
    pub start_after_perfect: u32,
    /// Largest joint step per cycle accepted in CMD (rad).
    pub max_step_rad: f64,
    /// How far a monitor-mode jntPos may be from the mirror (rad).
    pub mirror_tol_rad: f64,
}

impl Default for KrcModelConfig {
    fn default() -> Self {
        Self {
            control: ControlMode::Position,
            cycle_s: 0.001,
            start_after_perfect: 5,
            max_step_rad: 0.01,
            mirror_tol_rad: 1e-4,
        }
    }
}

const WINDOW: u32 = 10;

/// The KRC side of one arm.
#[derive(Debug, Clone)]
pub struct KrcModel {
    cfg: KrcModelConfig,
    msr: MsrDatagram,
    /// Bit i set: the answer i cycles ago was missed (bit 0 = the last cycle).
    missed: u32,
    answered: bool,
    started: bool,
    perfect_streak: u32,
    last_command: Option<RobotCommand>,
    interpolation_errors: u32,
    commands_applied: u64,
}

impl KrcModel {
    /// A KRC in monitor mode at `q0`, drives on, nothing answered yet.
    pub fn new(cfg: KrcModelConfig, q0: &Joints) -> Self {
        let mut msr = msr_template(cfg.control, q0);
        msr.intf.desired_msr_sample_time_s = cfg.cycle_s;
        msr.intf.desired_cmd_sample_time_s = cfg.cycle_s;
        Self {
            cfg,
            msr,
            missed: (1 << WINDOW) - 1,
            answered: false,
            started: false,
            perfect_streak: 0,
            last_command: None,
            interpolation_errors: 0,
            commands_applied: 0,
        }
    }

    /// Starts the next cycle: grades the previous one, steps the modelled KRL program and
    /// returns the measurement datagram to send. `sendSeqCount` wraps at u16. Fails only if a
    /// value set from outside ([`Self::set_cart_pos`]) is not finite.
    pub fn next_measurement(&mut self) -> Result<[u8; MSR_SIZE], FriError> {
        if self.started {
            self.missed = ((self.missed << 1) | u32::from(!self.answered)) & ((1 << WINDOW) - 1);
            if !self.answered {
                self.msr.intf.miss_counter = self.msr.intf.miss_counter.wrapping_add(1);
            }
            self.msr.header.send_seq = self.msr.header.send_seq.wrapping_add(1);
            self.msr.intf.timestamp_s += self.cfg.cycle_s;
        }
        self.started = true;
        self.answered = false;
        let misses = self.missed.count_ones();
        let quality = match misses {
            0 => Quality::Perfect,
            1 => Quality::Ok,
            2 | 3 => Quality::Bad,
            _ => Quality::Unacceptable,
        };
        self.msr.intf.quality = quality;
        self.msr.intf.answer_rate = 1.0 - f64::from(misses) / f64::from(WINDOW);
        self.msr.intf.miss_rate = f64::from(misses) / f64::from(WINDOW);
        let powered = self.msr.robot.power == ALL_DRIVES_ON && self.msr.robot.error == 0;
        match self.msr.intf.state {
            FriState::Monitor => {
                self.perfect_streak = if quality == Quality::Perfect && powered {
                    self.perfect_streak + 1
                } else {
                    0
                };
                if self.perfect_streak > self.cfg.start_after_perfect {
                    self.msr.intf.state = FriState::Command;
                }
            }
            FriState::Command if quality < Quality::Ok || !powered => self.enter_monitor(),
            _ => {}
        }
        self.msr.encode()
    }

    fn enter_monitor(&mut self) {
        self.msr.intf.state = FriState::Monitor;
        self.perfect_streak = 0;
    }

    fn interpolation_error(&mut self) {
        self.interpolation_errors += 1;
        self.enter_monitor();
    }

    /// Feeds one command datagram. An answer to an older measurement is late: ignored.
    pub fn on_command(&mut self, bytes: &[u8]) -> Result<(), FriError> {
        let c = CmdDatagram::decode(bytes)?;
        if c.header.refl_seq != self.msr.header.send_seq || self.answered {
            return Ok(());
        }
        self.answered = true;
        self.msr.header.refl_seq = c.header.send_seq;
        let cmd = c.cmd;
        let expected = self.cfg.control.flags();
        let total = self.msr.mirror_jnt_pos();
        match self.msr.intf.state {
            FriState::Command => {
                if cmd.flags != expected {
                    self.interpolation_error();
                    return Ok(());
                }
                if cmd.flags.contains(super::CmdFlags::JNTPOS) {
                    let step = (cmd.jnt_pos - total).abs().max();
                    if step > self.cfg.max_step_rad {
                        self.interpolation_error();
                        return Ok(());
                    }
                    self.msr.data.cmd_jnt_pos_fri_offset = cmd.jnt_pos - self.msr.data.cmd_jnt_pos;
                    self.msr.data.msr_jnt_pos = cmd.jnt_pos;
                }
                if cmd.flags.contains(super::CmdFlags::CARTPOS) {
                    self.msr.data.msr_cart_pos = cmd.cart_pos;
                }
                self.last_command = Some(cmd);
                self.commands_applied += 1;
            }
            _ => {
                let mirrors = !cmd.flags.contains(super::CmdFlags::JNTPOS)
                    || (cmd.jnt_pos - total).abs().max() <= self.cfg.mirror_tol_rad;
                if !mirrors {
                    self.interpolation_error();
                }
            }
        }
        Ok(())
    }

    /// The measurement as it stands (what the next datagram will carry, before grading).
    pub fn measurement(&self) -> &MsrDatagram {
        &self.msr
    }

    pub fn state(&self) -> FriState {
        self.msr.intf.state
    }

    pub fn quality(&self) -> Quality {
        self.msr.intf.quality
    }

    /// The joint position the KRC commands (cmdJntPos + FRI offset).
    pub fn commanded_jnt_pos(&self) -> Joints {
        self.msr.mirror_jnt_pos()
    }

    /// The last command applied in CMD.
    pub fn last_command(&self) -> Option<&RobotCommand> {
        self.last_command.as_ref()
    }

    /// Whether the current measurement has received its answer.
    pub fn is_answered(&self) -> bool {
        self.answered
    }

    pub fn interpolation_errors(&self) -> u32 {
        self.interpolation_errors
    }

    pub fn commands_applied(&self) -> u64 {
        self.commands_applied
    }

    /// The measured joint position of the next measurements (msrJntPos), for a model whose
    /// tracking is not ideal (`softcut sim-cell` measures its simulated arm). The commanded
    /// position (cmdJntPos + FRI offset) is left as commanded.
    pub fn set_msr_jnt_pos(&mut self, q: &Joints) {
        self.msr.data.msr_jnt_pos = *q;
    }

    /// Drive power bits (e.g. 0 = drives off: the model drops to MON).
    pub fn set_power(&mut self, power: u16) {
        self.msr.robot.power = power;
    }

    /// Drive error bits.
    pub fn set_error(&mut self, error: u16) {
        self.msr.robot.error = error;
    }

    /// The KRL program's Cartesian frames (cmdCartPos = msrCartPos = `frame`).
    pub fn set_cart_pos(&mut self, frame: CartFrame) {
        self.msr.data.cmd_cart_pos = frame;
        self.msr.data.msr_cart_pos = frame;
    }

    /// The estimated external TCP wrench (estExtTcpFT) of the next measurements, in the task
    /// frame, softcut's order (fx, fy, fz, mx, my, mz).
    pub fn set_est_ext_tcp_ft(&mut self, wrench_A: nalgebra::Vector6<f64>) {
        self.msr.data.est_ext_tcp_ft = wrench_A;
    }

    /// friStop: back to monitor mode.
    pub fn fri_stop(&mut self) {
        self.enter_monitor();
    }
}
