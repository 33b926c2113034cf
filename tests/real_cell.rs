//! `hw::RealCell` over real UDP on loopback: two KRC peers (`KrcModel`, each paced at 1 ms on
//! its own clock) and a Net F/T peer (`SensorModel`, a record every
//! 0.5 ms), each a thread behind its own 127.0.0.1 socket. Everything is bounded: peers run a
//! fixed number of cycles or until told to stop, every read has a timeout.
#![allow(non_snake_case)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use softcut::cell::{Cell, CellError, CutterCommand, PullerCommand};
use softcut::hw::fri::cart::{cart_impedance, KrcFrames};
use softcut::hw::fri::{
    CartFrame, CmdDatagram, ControlMode, FriState, Joints, KrcModel, KrcModelConfig, NotReady,
    RobotCommand,
};
use softcut::hw::netft::{Calibration, SensorModel, Status};
use softcut::hw::real_cell::{CUTTER, NETFT, PULLER};
use softcut::hw::{CellSockets, ConnectError, FriLink, NotReadyWhy, RealCell, RealCellConfig};

const CYCLE: Duration = Duration::from_millis(1);
const ANSWER_WAIT: Duration = Duration::from_millis(100);

#[derive(Clone, Default)]
struct KrcScript {
    control: Option<ControlMode>,
    cycles: u32,
    paced: bool,
    /// Wall time per cycle when paced (default 1 ms); the KRC's clock still counts 1 ms.
    period: Option<Duration>,
    fri_stop_at: Option<u32>,
    drop_answer_at: Option<u32>,
    /// (from cycle, for cycles): no datagram sent.
    silent: Option<(u32, u32)>,
    power_off_at: Option<u32>,
    est_ext_tcp_ft: Vector6<f64>,
    cart_pos: Option<CartFrame>,
}

/// What a KRC peer saw: per answer applied, the measurement's msrCartPos and the command.
struct KrcLog {
    model: KrcModel,
    answers: Vec<(CartFrame, RobotCommand)>,
}

struct Peer<T> {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<T>,
}

impl<T> Peer<T> {
    fn finish(self) -> T {
        self.stop.store(true, Ordering::SeqCst);
        self.handle.join().unwrap()
    }
}

fn q0() -> Joints {
    Joints::from_fn(|i, _| 0.1 * i as f64 - 0.3)
}

fn spawn_krc(sock: UdpSocket, to: SocketAddr, s: KrcScript) -> Peer<KrcLog> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let handle = std::thread::spawn(move || {
        let cfg = KrcModelConfig {
            control: s.control.unwrap_or(ControlMode::Position),
            ..KrcModelConfig::default()
        };
        let mut model = KrcModel::new(cfg, &q0());
        if let Some(f) = s.cart_pos {
            model.set_cart_pos(f);
        }
        model.set_est_ext_tcp_ft(s.est_ext_tcp_ft);
        sock.set_read_timeout(Some(Duration::from_millis(5)))
            .unwrap();
        let mut answers = Vec::new();
        let mut buf = [0u8; 2048];
        let t0 = Instant::now();
        for i in 0..s.cycles {
            if flag.load(Ordering::SeqCst) {
                break;
            }
            let next = t0 + s.period.unwrap_or(CYCLE) * (i + 1);
            if s.fri_stop_at == Some(i) {
                model.fri_stop();
            }
            if s.power_off_at == Some(i) {
                model.set_power(0);
            }
            let silent = s.silent.is_some_and(|(a, n)| i >= a && i < a + n);
            if !silent {
                let msr = model.next_measurement().unwrap();
                let seq = model.measurement().header.send_seq;
                sock.send_to(&msr, to).unwrap();
                let deadline = Instant::now() + ANSWER_WAIT;
                while Instant::now() < deadline && !flag.load(Ordering::SeqCst) {
                    let Ok((n, _)) = sock.recv_from(&mut buf) else {
                        continue;
                    };
                    let c = CmdDatagram::decode(&buf[..n]).unwrap();
                    if c.header.refl_seq != seq {
                        continue;
                    }
                    if s.drop_answer_at != Some(i) {
                        let cart = model.measurement().data.msr_cart_pos;
                        let state = model.state();
                        model.on_command(&buf[..n]).unwrap();
                        if state == FriState::Command {
                            answers.push((cart, c.cmd));
                        }
                    }
                    break;
                }
            }
            if s.paced || silent {
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
            }
        }
        KrcLog { model, answers }
    });
    Peer { stop, handle }
}

#[derive(Clone, Copy, Default)]
struct SensorScript {
    ignore_first_requests: u32,
    /// Stop sending after this many records (silence; the model still streams).
    silent_after: Option<u64>,
    /// From this record on, this status word.
    fault_at: Option<(u64, u32)>,
}

fn calibration() -> Calibration {
    Calibration::new(1_000_000.0, 1_000_000.0 / 0.05).unwrap()
}

fn spawn_sensor(sock: UdpSocket, wrench: Vector6<f64>, s: SensorScript) -> Peer<u64> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let handle = std::thread::spawn(move || {
        let mut model = SensorModel::new(calibration());
        // Non-blocking plus a sleep: SO_RCVTIMEO counts in kernel ticks (10 ms at HZ=100).
        sock.set_nonblocking(true).unwrap();
        let mut client = None;
        let mut ignore = s.ignore_first_requests;
        let mut sent = 0u64;
        let mut buf = [0u8; 64];
        let t0 = Instant::now();
        while !flag.load(Ordering::SeqCst) && t0.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_micros(500));
            if let Ok((n, from)) = sock.recv_from(&mut buf) {
                if ignore > 0 {
                    ignore -= 1;
                } else if model.on_request(&buf[..n]).is_ok() {
                    client = Some(from);
                }
            }
            if let Some((at, status)) = s.fault_at {
                if sent >= at {
                    model.set_status(Status(status));
                }
            }
            if let (Some(rec), Some(to)) = (model.record(&wrench), client) {
                if s.silent_after.is_none_or(|n| sent < n) {
                    sock.send_to(&rec, to).unwrap();
                    sent += 1;
                }
            }
        }
        sent
    });
    Peer { stop, handle }
}

fn frames() -> KrcFrames {
    KrcFrames {
        X_BK: Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.31),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        ),
        X_GT: Isometry3::translation(0.0, 0.0, 0.1),
        ..KrcFrames::default()
    }
}

fn X_BG() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.45, -0.1, 0.2),
        UnitQuaternion::from_euler_angles(3.0, 0.1, -0.4),
    )
}

fn puller_cmd() -> PullerCommand {
    PullerCommand {
        X_BG: X_BG(),
        stiffness: Vector6::new(800.0, 800.0, 800.0, 30.0, 30.0, 30.0),
        damping: Vector6::repeat(0.7),
        wrench_B: Vector6::new(0.0, -5.0, 1.0, 0.0, 0.02, 0.1),
    }
}

/// The KRC frame msrCartPos the puller peer starts from: the commanded pose, so the hold and the
/// command agree.
fn puller_cart() -> CartFrame {
    let f = frames();
    CartFrame::from_isometry(&(f.X_BK.inverse() * X_BG() * f.X_GT))
}

struct Rig {
    cell: RealCell,
    cutter: Peer<KrcLog>,
    puller: Peer<KrcLog>,
    sensor: Peer<u64>,
}

const WRENCH: [f64; 6] = [1.5, -2.25, 10.0, 0.1, -0.05, 0.02];
const EST_EXT: [f64; 6] = [0.0, 4.0, 0.0, 0.0, 0.0, 0.3];

/// Peers up, the cell connected (or the peers stopped and a panic naming the connect error).
fn rig(cutter: KrcScript, puller: KrcScript, sensor: SensorScript) -> Rig {
    let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let krc_c = UdpSocket::bind(lo).unwrap();
    let krc_p = UdpSocket::bind(lo).unwrap();
    let box_ = UdpSocket::bind(lo).unwrap();
    let mut config = RealCellConfig::new(
        FriLink {
            bind: lo,
            krc: Some(krc_c.local_addr().unwrap()),
        },
        FriLink {
            bind: lo,
            krc: Some(krc_p.local_addr().unwrap()),
        },
        lo,
        box_.local_addr().unwrap(),
        calibration(),
    );
    config.puller_frames = frames();
    config.netft_timeout_cycles = 20;
    // 40 ms of silence before a timeout: the peers pace with thread::sleep, which a shared
    // virtual machine overshoots by several ms now and then (a real KRC does not).
    config.fri_timeout_cycles = 40;
    let sockets = CellSockets::bind(&config).unwrap();
    let c = spawn_krc(krc_c, sockets.cutter.local_addr().unwrap(), cutter);
    let p = spawn_krc(
        krc_p,
        sockets.puller.local_addr().unwrap(),
        KrcScript {
            control: Some(ControlMode::CartImpedance),
            cart_pos: Some(puller_cart()),
            est_ext_tcp_ft: Vector6::from_row_slice(&EST_EXT),
            ..puller
        },
    );
    let s = spawn_sensor(box_, Vector6::from_row_slice(&WRENCH), sensor);
    match RealCell::connect_with(sockets, config, Duration::from_secs(3)) {
        Ok(cell) => Rig {
            cell,
            cutter: c,
            puller: p,
            sensor: s,
        },
        Err(e) => {
            c.finish();
            p.finish();
            s.finish();
            panic!("connect: {e}");
        }
    }
}

fn cutter_script() -> KrcScript {
    KrcScript {
        cycles: 2000,
        paced: true,
        ..KrcScript::default()
    }
}

/// Paced like the cutter but on its own clock: its thread in the cell answers it.
fn puller_script() -> KrcScript {
    KrcScript {
        cycles: 100_000,
        paced: true,
        ..KrcScript::default()
    }
}

/// Runs measure/command (the cutter ramping joint 7 by 0.5 mrad a cycle) until an error or
/// `max` cycles; returns the commands sent and the error.
fn run(cell: &mut RealCell, max: usize) -> (Vec<Joints>, Option<CellError>) {
    let mut sent = Vec::new();
    let mut q = None;
    for _ in 0..max {
        let m = match cell.measure() {
            Ok(m) => m,
            Err(e) => return (sent, Some(e)),
        };
        let qc: &mut Joints = q.get_or_insert(m.cutter.q);
        qc[6] += 0.0005;
        let c = CutterCommand {
            q_cmd: *qc,
            qdot_cmd: Joints::zeros(),
        };
        sent.push(*qc);
        if let Err(e) = cell.command(&c, &puller_cmd()) {
            return (sent, Some(e));
        }
    }
    (sent, None)
}

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|x| *x as f32).collect()
}

#[test]
fn connect_keeps_starting_the_sensor_while_a_krc_is_still_starting() {
    // The cutter's KRC cycles at 80 ms: its handshake (about 15 cycles, 1.2 s) outlasts the
    // sensor's budget of 10 requests 50 ms apart, and the sensor answers only its 13th request.
    // The connect restarts the sensor until both KRCs are ready and then succeeds (it used to
    // give up after 0.5 s and name the cutter's KRC, still in monitor mode).
    let r = rig(
        KrcScript {
            period: Some(Duration::from_millis(80)),
            ..cutter_script()
        },
        puller_script(),
        SensorScript {
            ignore_first_requests: 12,
            ..SensorScript::default()
        },
    );
    let stats = r.cell.stats();
    assert!(stats.netft.start_requests >= 13, "{stats:?}");
    assert!(stats.netft.records > 0, "{stats:?}");
    drop(r.cell);
    r.cutter.finish();
    r.puller.finish();
    r.sensor.finish();
}

#[test]
fn connect_measure_command_byte_checked_on_the_peers() {
    let mut r = rig(
        cutter_script(),
        puller_script(),
        SensorScript {
            ignore_first_requests: 2,
            ..SensorScript::default()
        },
    );
    let stats0 = r.cell.stats();
    assert!(stats0.netft.start_requests >= 3, "{stats0:?}");
    // The handshake took the modelled KRL start: PERFECT for 5 cycles after 10 clean ones.
    assert!(stats0.cutter.received >= 15, "{stats0:?}");

    let m = r.cell.measure().unwrap();
    // The wrench is the counts scaled: exactly what the calibration gives for them.
    let cal = calibration();
    let w = m.wrench.unwrap().wrench_S;
    let want = cal.to_si(&cal.to_counts(&Vector6::from_row_slice(&WRENCH)));
    assert_eq!(w, want);
    assert!((w - Vector6::from_row_slice(&WRENCH)).norm() < 1e-5);
    // estExtTcpFT (in A = T) moved to G, 0.1 m below T along z: f_G = f_A,
    // m_G = m_A + p_GT x f = (0, 0, 0.3) + (0, 0, 0.1) x (0, 4, 0) = (-0.4, 0, 0.3).
    let pw = m.puller_wrench.unwrap().wrench_S;
    assert!(
        (pw - Vector6::new(0.0, 4.0, 0.0, -0.4, 0.0, 0.3)).norm() < 1e-6,
        "{pw}"
    );
    assert!(
        (m.cutter.q - q0()).abs().max() < 1e-6,
        "mirrored until commanded"
    );
    assert_eq!(m.cutter.qdot, Joints::zeros());
    let mut q = m.cutter.q;
    q[6] += 0.0005;
    r.cell
        .command(
            &CutterCommand {
                q_cmd: q,
                qdot_cmd: Joints::zeros(),
            },
            &puller_cmd(),
        )
        .unwrap();
    let (mut sent, err) = run(&mut r.cell, 300);
    assert!(err.is_none(), "{err:?}");
    sent.insert(0, q);
    let m = r.cell.measure().unwrap();
    // qdot from successive msrJntPos: 0.5 mrad per 1 ms cycle.
    assert!((m.cutter.qdot[6] - 0.5).abs() < 1e-3, "{}", m.cutter.qdot);
    assert!(m.cutter.qdot.rows(0, 6).abs().max() < 1e-9);
    let stats = r.cell.stats();
    r.cell.stop().unwrap();
    eprintln!("{stats:#?}");

    let cutter = r.cutter.finish();
    let puller = r.puller.finish();
    r.sensor.finish();
    assert_eq!(cutter.model.interpolation_errors(), 0);
    assert_eq!(puller.model.interpolation_errors(), 0);
    assert_eq!(stats.cutter.missed, 0);
    assert_eq!(stats.cutter.refused + stats.puller.refused, 0);
    // Every puller measurement was answered by the cell's puller thread, none replaced unanswered.
    assert_eq!(stats.puller_superseded, 0);
    assert!(stats.puller.answered >= 300, "{stats:?}");
    // The cutter: every commanded jntPos arrived as sent (f32 on the wire), in order; the
    // answers in CMD before the first command are the mirror of q0.
    let jnt: Vec<Vec<f32>> = cutter
        .answers
        .iter()
        .map(|(_, c)| f32s(c.jnt_pos.as_slice()))
        .collect();
    let first = jnt
        .iter()
        .position(|j| *j == f32s(sent[0].as_slice()))
        .expect("the first command arrived");
    assert!(jnt[..first].iter().all(|j| *j == f32s(q0().as_slice())));
    for (k, s) in sent.iter().enumerate() {
        assert_eq!(jnt[first + k], f32s(s.as_slice()), "command {k}");
    }
    // The puller: every commanded answer is cart_impedance at the measurement it answers.
    let commanded: Vec<_> = puller
        .answers
        .iter()
        .filter(|(_, c)| c.add_tcp_ft != Vector6::zeros())
        .collect();
    assert!(commanded.len() >= 250, "{}", commanded.len());
    for (cart, c) in &commanded {
        let want = cart_impedance(&puller_cmd(), &frames(), &cart.to_isometry().unwrap()).unwrap();
        assert_eq!(
            f32s(&c.cart_pos.0),
            f32s(&CartFrame::from_isometry(&want.X_KT).0)
        );
        assert_eq!(
            f32s(c.cart_stiffness.as_slice()),
            f32s(want.stiffness.as_slice())
        );
        assert_eq!(
            f32s(c.cart_damping.as_slice()),
            f32s(want.damping.as_slice())
        );
        assert_eq!(
            f32s(c.add_tcp_ft.as_slice()),
            f32s(want.wrench_A.as_slice())
        );
        assert_eq!(c.flags, ControlMode::CartImpedance.flags());
    }
}

fn expect_device(e: Option<CellError>, dev: &str, needle: &str) {
    match e {
        Some(CellError::Device { device, message }) => {
            assert_eq!(device, dev, "{message}");
            assert!(message.contains(needle), "{device}: {message}");
        }
        other => panic!("expected a {dev} device error, got {other:?}"),
    }
}

/// The puller's measurement is timed on the cell clock by the cutter cycles since it came, not
/// by wall time alone: with both KRCs paced at 4 ms of wall time per 1 ms cycle (as lock-step
/// rehearsals run when the simulator is slow), it is as old as the KRC cycles that passed since
/// it came, though 4 ms of wall time passed per cycle.
#[test]
fn the_puller_is_timed_in_krc_cycles_when_the_cell_runs_slower_than_wall_time() {
    let slow = Some(Duration::from_millis(4));
    let mut r = rig(
        KrcScript {
            period: slow,
            ..cutter_script()
        },
        KrcScript {
            period: slow,
            ..puller_script()
        },
        SensorScript::default(),
    );
    let mut ages = Vec::new();
    let mut q = None;
    for _ in 0..100 {
        let m = r.cell.measure().unwrap();
        ages.push(m.t_s - m.puller.t_s);
        let q_cmd = *q.get_or_insert(m.cutter.q);
        r.cell
            .command(
                &CutterCommand {
                    q_cmd,
                    qdot_cmd: Joints::zeros(),
                },
                &puller_cmd(),
            )
            .unwrap();
    }
    r.cell.stop().unwrap();
    r.cutter.finish();
    r.puller.finish();
    r.sensor.finish();
    // Counted in KRC cycles of 1 ms, the typical age is at most one cycle and a peer that slips
    // adds one cycle per slipped 4 ms period; by wall time the typical age would be 2 ms (half a
    // period) and each slip 4 ms. How often and how long a VM stalls a thread is not the code's to
    // bound (ARCHITECTURE, real time), so the test bounds the median and the 90th percentile.
    assert!(ages.iter().all(|a| *a >= -1e-4), "{ages:?}");
    let mut sorted = ages.clone();
    sorted.sort_by(f64::total_cmp);
    assert!(sorted[ages.len() * 9 / 10] <= 3e-3 + 1e-6, "{ages:?}");
    assert!(sorted[ages.len() / 2] <= 1e-3 + 1e-6, "{ages:?}");
}

#[test]
fn cutter_back_to_monitor_mid_run_is_a_device_error_at_once() {
    let mut r = rig(
        KrcScript {
            fri_stop_at: Some(100),
            ..cutter_script()
        },
        puller_script(),
        SensorScript::default(),
    );
    let (sent, err) = run(&mut r.cell, 1000);
    expect_device(err, CUTTER, "Monitor");
    // On the first MON datagram (the 101st).
    assert_eq!(r.cell.stats().cutter.received, 101);
    // Latched: the cell stays failed.
    assert!(r.cell.measure().is_err());
    r.cell.stop().unwrap();
    let cutter = r.cutter.finish();
    r.puller.finish();
    r.sensor.finish();
    // Only the mirror left after MON (the model would count anything else), and the arm stayed
    // at the last command answered before the fault: the hold moved nothing.
    assert_eq!(cutter.model.interpolation_errors(), 0);
    let last = sent.last().unwrap();
    assert!((cutter.model.commanded_jnt_pos() - last).abs().max() < 1e-6);
}

/// One answer the KRC did not get lowers its quality from PERFECT to OK for its window: the KRC
/// stays in CMD (it falls back to MON only at BAD), so the cell keeps commanding, and counts it.
#[test]
fn one_missed_answer_lowers_quality_to_ok_and_the_cell_keeps_commanding() {
    let mut r = rig(
        KrcScript {
            drop_answer_at: Some(100),
            ..cutter_script()
        },
        puller_script(),
        SensorScript::default(),
    );
    let (sent, err) = run(&mut r.cell, 1000);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(sent.len(), 1000);
    assert!(r.cell.stats().cutter.received >= 1000);
    r.cell.stop().unwrap();
    r.cutter.finish();
    r.puller.finish();
    r.sensor.finish();
}

#[test]
fn lost_datagram_burst_is_a_timeout_after_the_configured_cycles() {
    let mut r = rig(
        KrcScript {
            silent: Some((100, 200)),
            ..cutter_script()
        },
        puller_script(),
        SensorScript::default(),
    );
    let timeout_s = f64::from(r.cell.config().fri_timeout_cycles) * r.cell.config().cycle_s;
    let (_, err) = run(&mut r.cell, 1000);
    match err {
        Some(CellError::Timeout { device, age_s }) => {
            assert_eq!(device, CUTTER);
            assert!(
                age_s > timeout_s && age_s < timeout_s + 0.03,
                "{age_s} vs {timeout_s}"
            );
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(r.cell.stats().cutter.received, 100);
    r.cutter.finish();
    r.puller.finish();
    r.sensor.finish();
}

#[test]
fn puller_silence_and_puller_drives_off_are_puller_errors() {
    let mut r = rig(
        cutter_script(),
        KrcScript {
            silent: Some((150, 100_000)),
            ..puller_script()
        },
        SensorScript::default(),
    );
    let (sent, err) = run(&mut r.cell, 1000);
    assert!(
        matches!(err, Some(CellError::Timeout { device, .. }) if device == PULLER),
        "{err:?}"
    );
    assert!(sent.len() < 150 + 40 + 60, "{}", sent.len()); // silent at 150, 40 cycles timeout
    r.cutter.finish();
    r.puller.finish();
    r.sensor.finish();

    let mut r = rig(
        cutter_script(),
        KrcScript {
            power_off_at: Some(100),
            ..puller_script()
        },
        SensorScript::default(),
    );
    let (_, err) = run(&mut r.cell, 1000);
    expect_device(err, PULLER, "not fit");
    r.cell.stop().unwrap();
    r.cutter.finish();
    let puller = r.puller.finish();
    r.sensor.finish();
    assert_eq!(puller.model.interpolation_errors(), 0);
}

/// The force sensor falling silent, or reporting a fault status, is not a cell error: the arms
/// are still commanded, the wrench the cell measures grows stale (the supervisor retracts and
/// withdraws on a wrench older than `max_sensor_age`), and the first fault is kept for the summary.
#[test]
fn netft_silence_and_a_fault_status_leave_a_stale_wrench_and_are_kept() {
    // 0.5 ms a record: silent about 0.25 s after the start.
    let mut r = rig(
        cutter_script(),
        puller_script(),
        SensorScript {
            silent_after: Some(500),
            ..SensorScript::default()
        },
    );
    let timeout_s = f64::from(r.cell.config().netft_timeout_cycles) * r.cell.config().cycle_s;
    let (sent, err) = run(&mut r.cell, 1500);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(sent.len(), 1500);
    let m = r.cell.measure().expect("the arms are still measured");
    if let Some(w) = m.wrench {
        assert!(m.t_s - w.t_s > timeout_s, "{} vs {}", m.t_s, w.t_s);
    }
    let fault = r.cell.netft_fault().map(str::to_string);
    assert!(fault.is_some(), "{:#?}", r.cell.stats());
    r.cell.stop().unwrap();
    r.cutter.finish();
    r.puller.finish();
    r.sensor.finish();

    let mut r = rig(
        cutter_script(),
        puller_script(),
        SensorScript {
            fault_at: Some((400, 0x0001_0000)),
            ..SensorScript::default()
        },
    );
    let (sent, err) = run(&mut r.cell, 1500);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(sent.len(), 1500);
    let fault = r.cell.netft_fault().unwrap_or_default().to_string();
    assert!(fault.contains("0x00010000"), "{fault}");
    r.cell.stop().unwrap();
    r.cutter.finish();
    r.puller.finish();
    r.sensor.finish();
}

#[test]
fn connect_names_the_device_that_is_not_ready() {
    // The puller's KRL program runs joint position mode, not Cartesian impedance.
    let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let krc_c = UdpSocket::bind(lo).unwrap();
    let krc_p = UdpSocket::bind(lo).unwrap();
    let silent_box = UdpSocket::bind(lo).unwrap();
    let mut config = RealCellConfig::new(
        FriLink {
            bind: lo,
            krc: Some(krc_c.local_addr().unwrap()),
        },
        FriLink {
            bind: lo,
            krc: None,
        },
        lo,
        silent_box.local_addr().unwrap(),
        calibration(),
    );
    config.netft_resend_after_s = 0.02;
    let sockets = CellSockets::bind(&config).unwrap();
    let c = spawn_krc(krc_c, sockets.cutter.local_addr().unwrap(), cutter_script());
    let p = spawn_krc(
        krc_p,
        sockets.puller.local_addr().unwrap(),
        KrcScript {
            control: Some(ControlMode::Position),
            ..puller_script()
        },
    );
    let t0 = Instant::now();
    let e = RealCell::connect_with(sockets, config.clone(), Duration::from_millis(400))
        .expect_err("not ready");
    assert!(t0.elapsed() < Duration::from_secs(2));
    match &e {
        ConnectError::NotReady {
            device,
            why: NotReadyWhy::Fri(NotReady::Mode { expected, got }),
            ..
        } => {
            assert_eq!(*device, PULLER);
            assert_eq!(*expected, ControlMode::CartImpedance);
            assert_eq!(*got, ControlMode::Position);
        }
        other => panic!("{other}"),
    }
    eprintln!("{e}");
    c.finish();
    p.finish();

    // Both KRCs fine, the sensor box silent: the Net F/T is named, after its 10 start requests.
    let krc_c = UdpSocket::bind(lo).unwrap();
    let krc_p = UdpSocket::bind(lo).unwrap();
    config.cutter.krc = Some(krc_c.local_addr().unwrap());
    let sockets = CellSockets::bind(&config).unwrap();
    let c = spawn_krc(krc_c, sockets.cutter.local_addr().unwrap(), cutter_script());
    let p = spawn_krc(
        krc_p,
        sockets.puller.local_addr().unwrap(),
        KrcScript {
            control: Some(ControlMode::CartImpedance),
            ..puller_script()
        },
    );
    let e = RealCell::connect_with(sockets, config, Duration::from_secs(3)).expect_err("not ready");
    match &e {
        ConnectError::NotReady {
            device,
            why: NotReadyWhy::NetFtNoRecord { start_requests },
            waited_s,
        } => {
            assert_eq!(*device, NETFT);
            assert_eq!(*start_requests, 10);
            assert!(*waited_s < 1.0, "{waited_s}");
        }
        other => panic!("{other}"),
    }
    eprintln!("{e}");
    c.finish();
    p.finish();
    let mut buf = [0u8; 16];
    silent_box
        .set_read_timeout(Some(Duration::from_millis(10)))
        .unwrap();
    assert!(
        silent_box.recv_from(&mut buf).is_ok(),
        "start requests sent"
    );
}
