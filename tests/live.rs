//! `softcut dry-run --live`: the real binary serving a dry run over the Foxglove WebSocket
//! protocol, read by a WebSocket client on loopback; every frame checked byte by byte against
//! the protocol's layout and against the message run.mcap holds at the same log time.

mod common;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use common::root;
use serde_json::{json, Value};
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::Message;

const SUBPROTOCOL: &str = "foxglove.websocket.v1";

fn request(addr: &str, protocol: Option<&str>) -> tungstenite::handshake::client::Request {
    let mut req = format!("ws://{addr}")
        .into_client_request()
        .expect("request");
    if let Some(p) = protocol {
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            HeaderValue::from_str(p).expect("header"),
        );
    }
    req
}

#[test]
fn a_live_dry_run_serves_exactly_what_it_records() {
    let t = tempfile::tempdir().expect("tempdir");
    let out = t.path().join("live");
    let mut child = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .args([
            "dry-run",
            "tasks/foam-block.yaml",
            "--vision-model",
            "projected",
            "--live",
            "127.0.0.1:0",
            "--out",
        ])
        .arg(&out)
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn softcut");
    let (tx, rx) = mpsc::channel::<String>();
    let stderr = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut lines = Vec::new();
    let addr = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(120))
            .expect("the live address on stderr");
        lines.push(line.clone());
        if let Some(rest) = line.strip_prefix("live: ws://") {
            break rest.split_whitespace().next().expect("address").to_string();
        }
    };

    // A client that does not offer the subprotocol is refused.
    match tungstenite::connect(request(&addr, None)) {
        Err(tungstenite::Error::Http(resp)) => assert_eq!(resp.status(), 400),
        other => panic!("expected HTTP 400, got {:?}", other.map(|_| ())),
    }

    let (mut ws, resp) = tungstenite::connect(request(&addr, Some(SUBPROTOCOL))).expect("connect");
    assert_eq!(
        resp.headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok()),
        Some(SUBPROTOCOL)
    );
    if let MaybeTlsStream::Plain(s) = ws.get_ref() {
        // A hang guard: the test fails rather than waits forever.
        s.set_read_timeout(Some(Duration::from_secs(120)))
            .expect("timeout");
    }
    let mut texts = Vec::new();
    while texts.len() < 2 {
        match ws.read().expect("server info and advertise") {
            Message::Text(t) => texts.push(serde_json::from_str::<Value>(&t).expect("JSON")),
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(texts[0]["op"], "serverInfo");
    assert!(texts[0]["name"]
        .as_str()
        .unwrap_or("")
        .starts_with("softcut"));
    assert_eq!(texts[1]["op"], "advertise");
    let channels = texts[1]["channels"].as_array().expect("channels");
    assert_eq!(channels.len(), softcut::record::TOPIC_COUNT);
    let id_of = |topic: &str| -> u64 {
        let c = channels
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic} advertised"));
        assert_eq!(c["encoding"], "json");
        assert_eq!(c["schemaEncoding"], "jsonschema");
        c["id"].as_u64().expect("id")
    };
    let subscribed: BTreeMap<u32, &str> = [(7, "/tf"), (9, "/plan/curve"), (11, "/control/terms")]
        .into_iter()
        .collect();
    let subs: Vec<Value> = subscribed
        .iter()
        .map(|(sub, topic)| json!({ "id": sub, "channelId": id_of(topic) }))
        .collect();
    ws.send(Message::Text(
        json!({ "op": "subscribe", "subscriptions": subs })
            .to_string()
            .into(),
    ))
    .expect("subscribe");

    // Every frame until the server closes at the run's end.
    let mut frames: Vec<(u32, u64, Vec<u8>)> = Vec::new();
    let mut closed = false;
    while !closed {
        match ws.read() {
            Ok(Message::Binary(b)) => {
                assert!(b.len() > 13, "{} bytes", b.len());
                assert_eq!(b[0], 0x01, "Message Data opcode");
                let sub = u32::from_le_bytes(b[1..5].try_into().expect("4 bytes"));
                let ts = u64::from_le_bytes(b[5..13].try_into().expect("8 bytes"));
                assert!(subscribed.contains_key(&sub), "subscription {sub}");
                frames.push((sub, ts, b[13..].to_vec()));
            }
            Ok(Message::Close(_)) => {
                // Answer the close (tungstenite queued the reply).
                let _ = ws.flush();
                closed = true;
            }
            Ok(Message::Text(t)) => panic!("unexpected text {t}"),
            Ok(_) => {}
            Err(tungstenite::Error::ConnectionClosed) => closed = true,
            Err(e) => panic!("read: {e}"),
        }
    }
    // A hang guard: softcut must end once the run has (the server's drain is bounded).
    let deadline = std::time::Instant::now() + Duration::from_secs(300);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            panic!("softcut did not exit after the live run ended");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    reader.join().expect("stderr reader");
    lines.extend(rx.try_iter());
    assert_eq!(status.code(), Some(0), "{}", lines.join("\n"));
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("live: closed (1 client(s) served")),
        "{}",
        lines.join("\n")
    );

    // Each frame is the recording's message at that log time, byte for byte.
    let bytes = std::fs::read(out.join("run.mcap")).expect("run.mcap");
    let mut recorded: BTreeMap<(String, u64), Vec<Vec<u8>>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        recorded
            .entry((m.channel.topic.clone(), m.log_time))
            .or_default()
            .push(m.data.to_vec());
    }
    let mut per_topic: BTreeMap<&str, usize> = BTreeMap::new();
    for (sub, ts, payload) in &frames {
        let topic = subscribed[sub];
        let same = recorded
            .get(&(topic.to_string(), *ts))
            .is_some_and(|v| v.contains(payload));
        assert!(same, "{topic} at {ts} ns is not in run.mcap as served");
        *per_topic.entry(topic).or_default() += 1;
    }
    // The plan's curve is written once, before any client can connect: it came by replay.
    assert_eq!(per_topic.get("/plan/curve"), Some(&1), "{per_topic:?}");
    let terms = per_topic.get("/control/terms").copied().unwrap_or(0);
    let tf = per_topic.get("/tf").copied().unwrap_or(0);
    assert!(terms > 1000 && tf > 200, "{per_topic:?}");
    // Frames of one subscription come in log-time order.
    for sub in subscribed.keys() {
        let ts: Vec<u64> = frames.iter().filter(|f| f.0 == *sub).map(|f| f.1).collect();
        assert!(ts.windows(2).all(|w| w[0] <= w[1]), "subscription {sub}");
    }
}

#[test]
fn a_bad_live_address_is_a_usage_error_before_anything_runs() {
    let t = tempfile::tempdir().expect("tempdir");
    let out = t.path().join("never");
    let o = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .args([
            "dry-run",
            "tasks/foam-block.yaml",
            "--live",
            "nowhere",
            "--out",
        ])
        .arg(&out)
        .current_dir(root())
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--live nowhere") && err.contains("host:port"),
        "{err}"
    );
    assert!(!out.exists(), "no run directory for a refused run");
}
