//! RDT codec and session tests. Expected bytes are written out by hand from
//! notes/netft-rdt.md (big-endian), independently of the encoder.
#![allow(non_snake_case)]

use super::*;

#[test]
fn requests_byte_by_byte() {
    assert_eq!(
        Request::start(0).encode(),
        [0x12, 0x34, 0x00, 0x02, 0, 0, 0, 0]
    );
    assert_eq!(
        Request::start(1000).encode(),
        [0x12, 0x34, 0x00, 0x02, 0, 0, 0x03, 0xE8]
    );
    assert_eq!(Request::stop().encode(), [0x12, 0x34, 0, 0, 0, 0, 0, 0]);
    assert_eq!(
        Request::bias().encode(),
        [0x12, 0x34, 0x00, 0x42, 0, 0, 0, 0]
    );
    let r = Request {
        command: RdtCommand::ResetThresholdLatch,
        sample_count: 0x0102_0304,
    };
    assert_eq!(r.encode(), [0x12, 0x34, 0x00, 0x41, 1, 2, 3, 4]);
    assert_eq!(Request::decode(&r.encode()), Ok(r));
    assert_eq!(
        Request::decode(&[0x34, 0x12, 0, 2, 0, 0, 0, 0]),
        Err(NetFtError::Header { got: 0x3412 })
    );
    assert_eq!(
        Request::decode(&[0x12, 0x34, 0, 1, 0, 0, 0, 0]),
        Err(NetFtError::Command { got: 1 })
    );
    assert_eq!(
        Request::decode(&[0x12, 0x34]),
        Err(NetFtError::WrongLength {
            expected: 8,
            got: 2
        })
    );
}

#[test]
fn record_byte_by_byte() {
    let mut b = vec![1, 2, 3, 4, 0xA0, 0xB0, 0xC0, 0xD0, 0x80, 0, 0, 0x01];
    b.extend_from_slice(&[0x00, 0x0F, 0x42, 0x40]); // Fx 1 000 000
    b.extend_from_slice(&[0xFF, 0xFF, 0xFF, 0xFF]); // Fy -1
    b.extend_from_slice(&[0xFF, 0xF0, 0xBD, 0xC0]); // Fz -1 000 000
    b.extend_from_slice(&[0x00, 0x00, 0x00, 0x7B]); // Tx 123
    b.extend_from_slice(&[0x7F, 0xFF, 0xFF, 0xFF]); // Ty i32::MAX
    b.extend_from_slice(&[0x80, 0x00, 0x00, 0x00]); // Tz i32::MIN
    let r = Record::decode(&b).unwrap();
    assert_eq!(r.rdt_sequence, 0x0102_0304);
    assert_eq!(r.ft_sequence, 0xA0B0_C0D0);
    assert_eq!(r.status, Status(0x8000_0001));
    assert_eq!(
        r.counts,
        [1_000_000, -1, -1_000_000, 123, i32::MAX, i32::MIN]
    );
    assert_eq!(r.encode().to_vec(), b);
    assert_eq!(r.status.set_bits().collect::<Vec<_>>(), vec![0, 31]);
    assert!(!r.status.is_ok() && Status(0).is_ok());
    for n in [0usize, 35, 37, 72] {
        assert_eq!(
            Record::decode(&vec![0; n]),
            Err(NetFtError::WrongLength {
                expected: 36,
                got: n
            })
        );
    }
}

#[test]
fn counts_to_si_use_force_and_torque_scales() {
    let cal = Calibration::new(1_000_000.0, 200_000.0).unwrap();
    let w = cal.to_si(&[1_000_000, -2_500_000, 0, 200_000, -100_000, 1]);
    assert_eq!(w, Vector6::new(1.0, -2.5, 0.0, 1.0, -0.5, 5e-6));
    assert_eq!(
        cal.to_counts(&w),
        [1_000_000, -2_500_000, 0, 200_000, -100_000, 1]
    );
    assert_eq!(cal.to_counts(&Vector6::repeat(f64::NAN)), [0; 6]);
    assert_eq!(cal.to_counts(&Vector6::repeat(1e300))[0], i32::MAX);
    assert!(Calibration::new(0.0, 1.0).is_err());
    assert!(Calibration::new(1.0, f64::NAN).is_err());
}

fn cal() -> Calibration {
    Calibration::new(1_000_000.0, 1_000_000.0).unwrap()
}

fn session() -> NetFtSession {
    NetFtSession::new(NetFtConfig {
        resend_after_s: 0.05,
        max_start_attempts: 3,
        timeout_s: 0.02,
        ..NetFtConfig::new(cal())
    })
    .unwrap()
}

#[test]
fn start_is_resent_until_records_arrive_then_gives_up() {
    let mut s = session();
    assert_eq!(s.start(0.0), [0x12, 0x34, 0x00, 0x02, 0, 0, 0, 0]);
    assert_eq!(s.poll(0.049).send, None);
    let p = s.poll(0.05);
    assert_eq!(p.send, Some(Request::start(0).encode()));
    assert_eq!(p.event, Some(Event::Resent { attempt: 2 }));
    assert_eq!(s.poll(0.06).send, None);
    assert_eq!(s.poll(0.10).event, Some(Event::Resent { attempt: 3 }));
    let p = s.poll(0.16);
    assert_eq!(
        (p.send, p.event),
        (None, Some(Event::StartFailed { attempts: 3 }))
    );
    assert_eq!(s.phase(), Phase::Failed);
    assert_eq!(s.stats().start_requests, 3);
    // A record in Failed is refused; a new start succeeds at the first record.
    let mut box_ = SensorModel::new(cal());
    box_.on_request(&Request::start(0).encode()).unwrap();
    let rec = box_.record(&Vector6::zeros()).unwrap();
    assert_eq!(s.receive(&rec, 0.2), Err(NetFtError::NotStreaming));
    s.start(0.3);
    let r = s.receive(&rec, 0.31).unwrap();
    assert_eq!(r.events, vec![Event::Streaming { attempts: 1 }]);
}

#[test]
fn gaps_wrap_stale_faults_and_timeout() {
    let mut s = session();
    let mut box_ = SensorModel::new(cal());
    box_.on_request(&s.start(0.0)).unwrap();
    let w = Vector6::new(1.0, -2.0, 3.0, 0.1, -0.2, 0.3);
    let mut t = 0.0;
    let mut feed = |s: &mut NetFtSession, rec: [u8; 36]| {
        t += 0.001;
        s.receive(&rec, t)
    };
    let r = feed(&mut s, box_.record(&w).unwrap()).unwrap();
    assert_eq!(r.events, vec![Event::Streaming { attempts: 1 }]);
    assert_eq!(r.sample.rdt_sequence, 1, "from 1");
    assert!((r.sample.wrench_S - w).norm() < 1e-6);
    // Two records lost.
    box_.drop_records(2);
    let r = feed(&mut s, box_.record(&w).unwrap()).unwrap();
    assert_eq!(
        r.events,
        vec![Event::Gap {
            expected: 2,
            got: 4,
            lost: 2
        }]
    );
    // A duplicate is stale.
    let rec = box_.record(&w).unwrap();
    feed(&mut s, rec).unwrap();
    assert_eq!(
        feed(&mut s, rec),
        Err(NetFtError::Stale { last: 5, got: 5 })
    );
    // An older record (a jump back by more than half the u32 range counts as older).
    box_.set_rdt_sequence(u32::MAX - 1);
    assert!(matches!(
        feed(&mut s, box_.record(&w).unwrap()),
        Err(NetFtError::Stale { .. })
    ));
    box_.set_rdt_sequence(5);
    // Faults: reported on change, cleared once.
    box_.set_status(Status(0x8000_0004));
    let r = feed(&mut s, box_.record(&w).unwrap()).unwrap();
    assert_eq!(
        r.events,
        vec![Event::Fault {
            status: Status(0x8000_0004)
        }]
    );
    assert!(feed(&mut s, box_.record(&w).unwrap())
        .unwrap()
        .events
        .is_empty());
    box_.set_status(Status(0));
    assert_eq!(
        feed(&mut s, box_.record(&w).unwrap()).unwrap().events,
        vec![Event::FaultCleared]
    );
    assert_eq!(s.stats().faulted, 2);
    // Silence: timeout, and the session restarts the stream.
    let last = s.latest().unwrap().t_s;
    assert_eq!(s.poll(last + 0.019).event, None);
    let p = s.poll(last + 0.021);
    assert!(matches!(p.event, Some(Event::Timeout { .. })));
    box_.on_request(&p.send.unwrap()).unwrap();
    let r = s.receive(&box_.record(&w).unwrap(), last + 0.03).unwrap();
    assert_eq!(r.events, vec![Event::Streaming { attempts: 1 }]);
    assert_eq!(r.sample.rdt_sequence, 1, "a new stream starts from 1 again");
    // Stop: in-flight records are refused.
    box_.on_request(&s.stop()).unwrap();
    assert!(!box_.is_streaming());
    assert!(box_.record(&w).is_none());
}

#[test]
fn u32_sequence_wraps_without_a_gap() {
    let mut s = session();
    let mut box_ = SensorModel::new(cal());
    box_.on_request(&s.start(0.0)).unwrap();
    box_.set_rdt_sequence(u32::MAX - 2);
    let mut seen = vec![];
    for k in 0..4 {
        let r = s
            .receive(&box_.record(&Vector6::zeros()).unwrap(), k as f64 * 1e-3)
            .unwrap();
        seen.push(r.sample.rdt_sequence);
        let gaps = r
            .events
            .iter()
            .filter(|e| matches!(e, Event::Gap { .. }))
            .count();
        assert_eq!(gaps, 0, "{seen:?}");
    }
    assert_eq!(seen, vec![u32::MAX - 1, u32::MAX, 0, 1]);
    assert_eq!(s.stats().lost, 0);
}

#[test]
fn tare_in_the_session_and_finite_streams() {
    let mut s = NetFtSession::new(NetFtConfig {
        sample_count: 8,
        ..NetFtConfig::new(cal())
    })
    .unwrap();
    let mut box_ = SensorModel::new(cal());
    box_.on_request(&s.start(0.0)).unwrap();
    s.begin_tare(4);
    let mut events = vec![];
    for k in 0..8 {
        let w = Vector6::repeat(0.5 + if k % 2 == 0 { 0.001 } else { -0.001 });
        events.extend(
            s.receive(&box_.record(&w).unwrap(), k as f64 * 1e-3)
                .unwrap()
                .events,
        );
    }
    let done = events.iter().find_map(|e| match e {
        Event::TareDone { mean_S } => Some(*mean_S),
        _ => None,
    });
    assert!((done.unwrap() - Vector6::repeat(0.5)).norm() < 1e-9);
    assert_eq!(events.last(), Some(&Event::Finished));
    assert_eq!(s.phase(), Phase::Idle);
    assert!(
        box_.record(&Vector6::zeros()).is_none(),
        "the box sent its 8"
    );
    // A faulted record aborts a tare.
    let mut s = session();
    box_.on_request(&s.start(0.0)).unwrap();
    s.begin_tare(4);
    s.receive(&box_.record(&Vector6::zeros()).unwrap(), 0.0)
        .unwrap();
    box_.set_status(Status(1));
    let r = s
        .receive(&box_.record(&Vector6::zeros()).unwrap(), 0.001)
        .unwrap();
    assert!(r.events.contains(&Event::TareAborted { status: Status(1) }));
    assert!(s.tare().is_none());
}

#[test]
fn sensor_model_software_bias() {
    let mut box_ = SensorModel::new(cal());
    box_.on_request(&Request::start(0).encode()).unwrap();
    let w = Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0);
    box_.record(&w).unwrap();
    box_.on_request(&Request::bias().encode()).unwrap();
    let r = Record::decode(&box_.record(&w).unwrap()).unwrap();
    assert_eq!(r.counts, [0; 6]);
    assert!(NetFtSession::new(NetFtConfig {
        timeout_s: 0.0,
        ..NetFtConfig::new(cal())
    })
    .is_err());
}
