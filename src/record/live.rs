//! `--live`: a run served over the Foxglove WebSocket protocol (subprotocol
//! `foxglove.websocket.v1`, github.com/foxglove/ws-protocol docs/spec.md) while it records.
//!
//! The recorder's writer thread hands every message it writes to [`LiveServer::publish`], with
//! the bytes and the log time it writes to run.mcap: a live client sees exactly the recording.
//! Channels are the recording's (one per [`Topic`], id = its index + 1, JSON messages, JSON
//! Schema). Nothing here can slow the run: each client has a bounded queue that drops (and
//! counts) what a slow client cannot take, its own thread, bounded reads (64 KiB per client
//! message) and a bounded write buffer. A client that connects late gets, on subscribing, the
//! channel's first and latest messages (the plan's curve and camera calibration are written
//! once, at the start), then the live stream.

use std::collections::BTreeMap;
use std::io;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use serde_json::{json, Value};
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::http::{HeaderValue, StatusCode};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message, WebSocket};

use super::{Topic, TOPIC_COUNT};

/// The only subprotocol served.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// Opcode of a server's binary Message Data.
pub const OP_MESSAGE_DATA: u8 = 0x01;
/// Clients served at once; more are refused (their connection closed).
pub const MAX_CLIENTS: usize = 8;
/// Messages queued per client before newer ones are dropped.
const CLIENT_QUEUE: usize = 4096;
/// Largest message or frame a client may send (a subscribe is a few hundred bytes).
const MAX_CLIENT_MESSAGE: usize = 64 * 1024;
/// Largest backlog of frames written to a client's socket but not yet taken by it.
const MAX_WRITE_BUFFER: usize = 64 << 20;
/// How long a client may take over its WebSocket handshake.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);
/// How long one write to a client may block before the client is dropped.
const WRITE_TIMEOUT: Duration = Duration::from_secs(2);
/// The client thread's wait for a client message between forwarding rounds.
const POLL: Duration = Duration::from_millis(10);
/// Queued messages forwarded per round.
const ROUND: usize = 1024;

/// Channel id of a topic: its index in [`Topic::ALL`] plus 1.
pub fn channel_id(topic: Topic) -> u32 {
    u32::try_from(topic.index()).unwrap_or(u32::MAX - 1) + 1
}

/// Message Data: opcode 0x01, the subscription id (u32, little-endian), the receive timestamp
/// (u64 ns, little-endian), the payload.
pub fn message_data(subscription: u32, log_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(13 + payload.len());
    out.push(OP_MESSAGE_DATA);
    out.extend_from_slice(&subscription.to_le_bytes());
    out.extend_from_slice(&log_time_ns.to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// The Server Info message: no optional capability.
pub fn server_info(session_id: &str) -> Value {
    json!({
        "op": "serverInfo",
        "name": format!("softcut {}", crate::build_info::short()),
        "capabilities": [],
        "metadata": {},
        "sessionId": session_id,
    })
}

/// The Advertise message of every recorded channel.
pub fn advertise() -> Value {
    let channels: Vec<Value> = Topic::ALL
        .iter()
        .map(|t| {
            json!({
                "id": channel_id(*t),
                "topic": t.name(),
                "encoding": "json",
                "schemaName": t.schema_name(),
                "schema": t.schema_json(),
                "schemaEncoding": "jsonschema",
            })
        })
        .collect();
    json!({ "op": "advertise", "channels": channels })
}

#[derive(Clone)]
struct Item {
    channel: u32,
    log_time_ns: u64,
    data: Arc<[u8]>,
}

struct Inner {
    clients: Mutex<Vec<SyncSender<Item>>>,
    /// Per channel: its first and its latest message.
    latched: Mutex<Vec<(Option<Item>, Option<Item>)>>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    quit: AtomicBool,
    dropped: AtomicU64,
    served: AtomicU64,
    session: String,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The WebSocket server of one run.
pub struct LiveServer {
    addr: SocketAddr,
    inner: Arc<Inner>,
    accept: Mutex<Option<JoinHandle<()>>>,
}

impl std::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveServer")
            .field("addr", &self.addr)
            .finish()
    }
}

impl LiveServer {
    /// Listens on `addr` (port 0: any free port, see [`LiveServer::local_addr`]) and accepts
    /// clients on a thread of its own until [`LiveServer::shutdown`].
    pub fn bind(addr: SocketAddr, session_id: &str) -> io::Result<LiveServer> {
        let listener = TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let inner = Arc::new(Inner {
            clients: Mutex::new(Vec::new()),
            latched: Mutex::new(vec![(None, None); TOPIC_COUNT]),
            threads: Mutex::new(Vec::new()),
            quit: AtomicBool::new(false),
            dropped: AtomicU64::new(0),
            served: AtomicU64::new(0),
            session: session_id.to_string(),
        });
        let accept_inner = Arc::clone(&inner);
        let accept = std::thread::Builder::new()
            .name("softcut-live".into())
            .spawn(move || accept_loop(&listener, &accept_inner))?;
        Ok(LiveServer {
            addr,
            inner,
            accept: Mutex::new(Some(accept)),
        })
    }

    /// The address clients connect to.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Messages a slow client could not take (dropped from its queue), over all clients.
    pub fn dropped(&self) -> u64 {
        self.inner.dropped.load(Ordering::Relaxed)
    }

    /// Clients that completed the handshake.
    pub fn clients_served(&self) -> u64 {
        self.inner.served.load(Ordering::Relaxed)
    }

    /// One recorded message, as written to run.mcap (`log_time_ns` since the Unix epoch).
    /// Never blocks on a client.
    pub fn publish(&self, topic: Topic, log_time_ns: u64, data: &[u8]) {
        let item = Item {
            channel: channel_id(topic),
            log_time_ns,
            data: Arc::from(data),
        };
        if let Some(slot) = lock(&self.inner.latched).get_mut(topic.index()) {
            if slot.0.is_none() {
                slot.0 = Some(item.clone());
            } else {
                slot.1 = Some(item.clone());
            }
        }
        let mut clients = lock(&self.inner.clients);
        clients.retain(|tx| match tx.try_send(item.clone()) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.inner.dropped.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        });
    }

    /// Stops accepting, lets every client take what is queued for it, closes the connections
    /// and joins the threads (each ends within its write timeout). Idempotent.
    pub fn shutdown(&self) {
        self.inner.quit.store(true, Ordering::SeqCst);
        if let Some(h) = lock(&self.accept).take() {
            let _ = h.join();
        }
        // Dropping the senders tells each client thread that the stream has ended.
        lock(&self.inner.clients).clear();
        let threads: Vec<_> = lock(&self.inner.threads).drain(..).collect();
        for h in threads {
            let _ = h.join();
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn accept_loop(listener: &TcpListener, inner: &Arc<Inner>) {
    while !inner.quit.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, _)) => {
                let mut threads = lock(&inner.threads);
                threads.retain(|h| !h.is_finished());
                if threads.len() >= MAX_CLIENTS {
                    drop(stream);
                    continue;
                }
                let client_inner = Arc::clone(inner);
                if let Ok(h) = std::thread::Builder::new()
                    .name("softcut-live-client".into())
                    .spawn(move || serve(stream, &client_inner))
                {
                    threads.push(h);
                }
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

/// The handshake's subprotocol check: a client that does not offer foxglove.websocket.v1 is
/// answered 400.
#[allow(clippy::result_large_err)]
fn choose_subprotocol(req: &Request, mut resp: Response) -> Result<Response, ErrorResponse> {
    let offered = req
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == SUBPROTOCOL);
    if !offered {
        let mut e = ErrorResponse::new(Some(format!(
            "softcut serves the subprotocol {SUBPROTOCOL} only"
        )));
        *e.status_mut() = StatusCode::BAD_REQUEST;
        return Err(e);
    }
    resp.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static(SUBPROTOCOL),
    );
    Ok(resp)
}

fn text(v: &Value) -> Message {
    Message::Text(v.to_string().into())
}

fn serve(stream: TcpStream, inner: &Arc<Inner>) {
    let setup = stream
        .set_nonblocking(false)
        .and_then(|()| stream.set_read_timeout(Some(HANDSHAKE_TIMEOUT)))
        .and_then(|()| stream.set_write_timeout(Some(WRITE_TIMEOUT)))
        .and_then(|()| stream.set_nodelay(true));
    if setup.is_err() {
        return;
    }
    let config = WebSocketConfig::default()
        .max_message_size(Some(MAX_CLIENT_MESSAGE))
        .max_frame_size(Some(MAX_CLIENT_MESSAGE))
        .max_write_buffer_size(MAX_WRITE_BUFFER);
    let Ok(mut ws) = tungstenite::accept_hdr_with_config(stream, choose_subprotocol, Some(config))
    else {
        return;
    };
    if ws.get_ref().set_read_timeout(Some(POLL)).is_err() {
        return;
    }
    // Registered before the advertisement: nothing published after it is missed.
    let (tx, rx) = sync_channel(CLIENT_QUEUE);
    lock(&inner.clients).push(tx);
    inner.served.fetch_add(1, Ordering::Relaxed);
    if ws.send(text(&server_info(&inner.session))).is_err() || ws.send(text(&advertise())).is_err()
    {
        return;
    }
    client_loop(&mut ws, &rx, inner);
}

/// A read or write that timed out (nothing arrived, or the socket is full for now): not a
/// failure of the connection.
fn only_timed_out(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(e)
        if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut))
}

/// Subscriptions of one client: channel id -> (subscription id, the log time up to which the
/// channel was replayed on subscribing: queued messages up to it are not sent again).
type Subscriptions = BTreeMap<u32, (u32, Option<u64>)>;

fn client_loop(ws: &mut WebSocket<TcpStream>, rx: &Receiver<Item>, inner: &Arc<Inner>) {
    let mut subs = Subscriptions::new();
    loop {
        match ws.read() {
            Ok(Message::Text(t)) => {
                let replay = handle_op(t.as_str(), &mut subs, inner);
                for (sub, item) in replay {
                    let frame = message_data(sub, item.log_time_ns, &item.data);
                    if ws.write(Message::Binary(frame.into())).is_err() {
                        return;
                    }
                }
            }
            Ok(Message::Close(_)) => return,
            Ok(_) => {}
            Err(e) if only_timed_out(&e) => {}
            Err(_) => return,
        }
        let mut ended = false;
        for _ in 0..ROUND {
            match rx.try_recv() {
                Ok(item) => {
                    let sub = subs.get(&item.channel);
                    if let Some((sub, _)) =
                        sub.filter(|(_, upto)| upto.is_none_or(|u| item.log_time_ns > u))
                    {
                        let frame = message_data(*sub, item.log_time_ns, &item.data);
                        if ws.write(Message::Binary(frame.into())).is_err() {
                            return;
                        }
                    }
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    ended = true;
                    break;
                }
            }
        }
        match ws.flush() {
            Ok(()) => {}
            Err(e) if only_timed_out(&e) => {}
            Err(_) => return,
        }
        if ended {
            let _ = ws.close(None);
            let _ = ws.flush();
            return;
        }
    }
}

/// A client's JSON message: subscribe (answered with each new channel's first and latest
/// messages, to replay) or unsubscribe; anything else is ignored.
fn handle_op(t: &str, subs: &mut Subscriptions, inner: &Inner) -> Vec<(u32, Item)> {
    let mut replay = Vec::new();
    let Ok(v) = serde_json::from_str::<Value>(t) else {
        return replay;
    };
    match v.get("op").and_then(Value::as_str) {
        Some("subscribe") => {
            let list = v.get("subscriptions").and_then(Value::as_array);
            for s in list.into_iter().flatten() {
                let id = s.get("id").and_then(Value::as_u64).map(u32::try_from);
                let ch = s
                    .get("channelId")
                    .and_then(Value::as_u64)
                    .map(u32::try_from);
                let (Some(Ok(id)), Some(Ok(ch))) = (id, ch) else {
                    continue;
                };
                let known = Topic::ALL.iter().any(|t| channel_id(*t) == ch);
                // One subscription per channel, and no id used twice.
                if !known || subs.contains_key(&ch) || subs.values().any(|v| v.0 == id) {
                    continue;
                }
                let mut upto: Option<u64> = None;
                let latched = lock(&inner.latched);
                if let Some((first, last)) = latched.get(ch as usize - 1) {
                    for item in [first, last].into_iter().flatten() {
                        upto = Some(upto.map_or(item.log_time_ns, |u| u.max(item.log_time_ns)));
                        replay.push((id, item.clone()));
                    }
                }
                subs.insert(ch, (id, upto));
            }
        }
        Some("unsubscribe") => {
            let list = v.get("subscriptionIds").and_then(Value::as_array);
            for id in list.into_iter().flatten().filter_map(Value::as_u64) {
                subs.retain(|_, s| u64::from(s.0) != id);
            }
        }
        _ => {}
    }
    replay
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_data_is_the_documented_layout() {
        let f = message_data(0x0403_0201, 0x0c0b_0a09_0807_0605, b"{}");
        assert_eq!(
            f,
            [
                0x01, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0a, 0x0b, 0x0c, b'{',
                b'}'
            ]
        );
    }

    #[test]
    fn every_topic_is_advertised_once_with_its_schema() {
        let a = advertise();
        let ch = a["channels"].as_array().unwrap();
        assert_eq!(ch.len(), TOPIC_COUNT);
        for (c, t) in ch.iter().zip(Topic::ALL) {
            assert_eq!(c["id"], channel_id(t));
            assert_eq!(c["topic"], t.name());
            assert_eq!(c["schemaName"], t.schema_name());
            let schema: Value = serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
            assert!(schema.is_object());
        }
    }
}
