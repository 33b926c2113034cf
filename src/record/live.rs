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
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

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
/// Bytes queued per client before newer messages are dropped.
const MAX_QUEUED_BYTES: usize = 16 << 20;
/// Largest message or frame a client may send (a subscribe is a few hundred bytes).
const MAX_CLIENT_MESSAGE: usize = 64 * 1024;
/// Bound of tungstenite's write buffer (frames written but not yet flushed to the socket).
const MAX_WRITE_BUFFER: usize = 64 << 20;
/// How long a client may take to receive what was queued for it when the run ends.
pub const DRAIN_TIMEOUT: Duration = Duration::from_secs(3);
/// How long a client may take over its WebSocket handshake (in all).
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);
/// The handshake's read polls (a quitting server is noticed within one).
const HANDSHAKE_POLL: Duration = Duration::from_millis(50);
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
    /// Order of publication, from 1: what a client has consumed is known by it.
    seq: u64,
    channel: u32,
    log_time_ns: u64,
    data: Arc<[u8]>,
}

/// One client's end of the stream: its queue, and the bytes queued in it.
struct Client {
    tx: SyncSender<Item>,
    queued_bytes: Arc<AtomicUsize>,
}

/// The clients and the publication counter, under one lock: a client registers between two
/// publications, so it knows which ones its queue holds.
struct Clients {
    list: Vec<Client>,
    next_seq: u64,
}

struct Inner {
    clients: Mutex<Clients>,
    /// Per channel: its first and its latest message. Locked after `clients` when both are.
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
            clients: Mutex::new(Clients {
                list: Vec::new(),
                next_seq: 1,
            }),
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
        let mut clients = lock(&self.inner.clients);
        let item = Item {
            seq: clients.next_seq,
            channel: channel_id(topic),
            log_time_ns,
            data: Arc::from(data),
        };
        clients.next_seq += 1;
        if let Some(slot) = lock(&self.inner.latched).get_mut(topic.index()) {
            if slot.0.is_none() {
                slot.0 = Some(item.clone());
            } else {
                slot.1 = Some(item.clone());
            }
        }
        let bytes = item.data.len();
        clients.list.retain(|c| {
            if c.queued_bytes.load(Ordering::Acquire) + bytes > MAX_QUEUED_BYTES {
                self.inner.dropped.fetch_add(1, Ordering::Relaxed);
                return true;
            }
            match c.tx.try_send(item.clone()) {
                Ok(()) => {
                    c.queued_bytes.fetch_add(bytes, Ordering::AcqRel);
                    true
                }
                Err(TrySendError::Full(_)) => {
                    self.inner.dropped.fetch_add(1, Ordering::Relaxed);
                    true
                }
                Err(TrySendError::Disconnected(_)) => false,
            }
        });
    }

    /// Stops accepting, lets every client take what is queued for it (for at most
    /// [`DRAIN_TIMEOUT`]), closes the connections and joins the threads. Idempotent.
    pub fn shutdown(&self) {
        self.inner.quit.store(true, Ordering::SeqCst);
        if let Some(h) = lock(&self.accept).take() {
            let _ = h.join();
        }
        // Dropping the senders tells each client thread that the stream has ended; a client
        // still in its handshake sees `quit` and never registers.
        lock(&self.inner.clients).list.clear();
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

/// A client's socket with an overall deadline: past it, a read times out and a write fails, so
/// neither a slow handshake nor a client that takes its last frames at a trickle holds a
/// thread (the per-call socket timeouts restart with every byte).
struct Deadlined {
    stream: TcpStream,
    deadline: Option<Instant>,
    /// During the handshake a read waits in short polls and gives up once the server quits.
    handshake: Option<Arc<Inner>>,
}

impl Deadlined {
    fn left(&self) -> Option<Duration> {
        self.deadline
            .map(|d| d.saturating_duration_since(Instant::now()))
    }
}

impl io::Read for Deadlined {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        loop {
            if let Some(left) = self.left() {
                if left.is_zero() {
                    return Err(io::ErrorKind::TimedOut.into());
                }
                let poll = self.stream.read_timeout()?.unwrap_or(left).min(left);
                self.stream.set_read_timeout(Some(poll))?;
            }
            match self.stream.read(buf) {
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    match &self.handshake {
                        Some(inner) if !inner.quit.load(Ordering::SeqCst) => continue,
                        _ => return Err(e),
                    }
                }
                r => return r,
            }
        }
    }
}

impl io::Write for Deadlined {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.left().is_some_and(|l| l.is_zero()) {
            return Err(io::ErrorKind::BrokenPipe.into());
        }
        self.stream.write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.stream.flush()
    }
}

fn text(v: &Value) -> Message {
    Message::Text(v.to_string().into())
}

fn serve(stream: TcpStream, inner: &Arc<Inner>) {
    let setup = stream
        .set_nonblocking(false)
        .and_then(|()| stream.set_read_timeout(Some(HANDSHAKE_POLL)))
        .and_then(|()| stream.set_write_timeout(Some(WRITE_TIMEOUT)))
        .and_then(|()| stream.set_nodelay(true));
    if setup.is_err() {
        return;
    }
    let config = WebSocketConfig::default()
        .max_message_size(Some(MAX_CLIENT_MESSAGE))
        .max_frame_size(Some(MAX_CLIENT_MESSAGE))
        .max_write_buffer_size(MAX_WRITE_BUFFER);
    let socket = Deadlined {
        stream,
        deadline: Some(Instant::now() + HANDSHAKE_TIMEOUT),
        handshake: Some(Arc::clone(inner)),
    };
    let Ok(mut ws) = tungstenite::accept_hdr_with_config(socket, choose_subprotocol, Some(config))
    else {
        return;
    };
    ws.get_mut().deadline = None;
    ws.get_mut().handshake = None;
    if ws.get_ref().stream.set_read_timeout(Some(POLL)).is_err() {
        return;
    }
    let (tx, rx) = sync_channel(CLIENT_QUEUE);
    let queued_bytes = Arc::new(AtomicUsize::new(0));
    // Registered before the advertisement: every publication from `first_queued` on is queued.
    let first_queued = {
        let mut clients = lock(&inner.clients);
        if inner.quit.load(Ordering::SeqCst) {
            return;
        }
        clients.list.push(Client {
            tx,
            queued_bytes: Arc::clone(&queued_bytes),
        });
        clients.next_seq
    };
    inner.served.fetch_add(1, Ordering::Relaxed);
    if ws.send(text(&server_info(&inner.session))).is_err() || ws.send(text(&advertise())).is_err()
    {
        return;
    }
    client_loop(&mut ws, &rx, &queued_bytes, first_queued, inner);
}

/// A read or write that timed out (nothing arrived, or the socket is full for now): not a
/// failure of the connection.
fn only_timed_out(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(e)
        if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut))
}

/// Subscriptions of one client: channel id -> subscription id.
type Subscriptions = BTreeMap<u32, u32>;

fn client_loop(
    ws: &mut WebSocket<Deadlined>,
    rx: &Receiver<Item>,
    queued_bytes: &AtomicUsize,
    first_queued: u64,
    inner: &Arc<Inner>,
) {
    let mut subs = Subscriptions::new();
    // The last publication this client has taken from its queue (sent, or not subscribed).
    let mut consumed = first_queued.saturating_sub(1);
    loop {
        if inner.quit.load(Ordering::SeqCst) && ws.get_ref().deadline.is_none() {
            ws.get_mut().deadline = Some(Instant::now() + DRAIN_TIMEOUT);
        }
        if ws.get_ref().left().is_some_and(|l| l.is_zero()) {
            return;
        }
        match ws.read() {
            Ok(Message::Text(t)) => {
                for (sub, item) in handle_op(t.as_str(), &mut subs, consumed, inner) {
                    let frame = message_data(sub, item.log_time_ns, &item.data);
                    if ws.write(Message::Binary(frame.into())).is_err() {
                        return;
                    }
                }
            }
            Ok(Message::Close(_)) => {
                // tungstenite queued the reply: send it.
                let _ = ws.flush();
                return;
            }
            Ok(_) => {}
            Err(e) if only_timed_out(&e) => {}
            Err(_) => return,
        }
        let mut ended = false;
        for _ in 0..ROUND {
            match rx.try_recv() {
                Ok(item) => {
                    queued_bytes.fetch_sub(item.data.len(), Ordering::AcqRel);
                    consumed = item.seq;
                    if let Some(sub) = subs.get(&item.channel) {
                        let frame = message_data(*sub, item.log_time_ns, &item.data);
                        if ws.write(Message::Binary(frame.into())).is_err() {
                            return;
                        }
                    }
                }
                Err(TryRecvError::Empty) => break,
                // The run has ended (shutdown dropped the sender) and everything queued was taken.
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
            close(ws);
            return;
        }
    }
}

/// Sends Close and waits (within the drain deadline) for the client's, so that the last frames
/// are not lost to a reset.
fn close(ws: &mut WebSocket<Deadlined>) {
    if ws.get_ref().deadline.is_none() {
        ws.get_mut().deadline = Some(Instant::now() + DRAIN_TIMEOUT);
    }
    if ws.close(None).is_err() {
        return;
    }
    loop {
        match ws.read() {
            Ok(_) => {}
            Err(e) if only_timed_out(&e) && ws.get_ref().left().is_none_or(|l| !l.is_zero()) => {}
            Err(_) => return,
        }
    }
}

/// A client's JSON message: subscribe (answered with each new channel's first and latest
/// messages among those this client missed, that is published up to `consumed`) or
/// unsubscribe; anything else is ignored.
fn handle_op(t: &str, subs: &mut Subscriptions, consumed: u64, inner: &Inner) -> Vec<(u32, Item)> {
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
                if !known || subs.contains_key(&ch) || subs.values().any(|v| *v == id) {
                    continue;
                }
                subs.insert(ch, id);
                // Later publications are still in the queue and now reach the subscription.
                let latched = lock(&inner.latched);
                if let Some((first, last)) = latched.get(ch as usize - 1) {
                    for item in [first, last].into_iter().flatten() {
                        if item.seq <= consumed {
                            replay.push((id, item.clone()));
                        }
                    }
                }
            }
        }
        Some("unsubscribe") => {
            let list = v.get("subscriptionIds").and_then(Value::as_array);
            for id in list.into_iter().flatten().filter_map(Value::as_u64) {
                subs.retain(|_, s| u64::from(*s) != id);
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

    type Client = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>;

    fn connect(addr: SocketAddr) -> Client {
        use tungstenite::client::IntoClientRequest;
        let mut req = format!("ws://{addr}").into_client_request().unwrap();
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            HeaderValue::from_static(SUBPROTOCOL),
        );
        let (mut ws, _) = tungstenite::connect(req).unwrap();
        if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_ref() {
            s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        }
        for op in ["serverInfo", "advertise"] {
            match ws.read().unwrap() {
                Message::Text(t) => {
                    let v: Value = serde_json::from_str(t.as_str()).unwrap();
                    assert_eq!(v["op"], op);
                }
                other => panic!("{other:?}"),
            }
        }
        ws
    }

    fn subscribe(ws: &mut Client, subs: &[(u32, Topic)]) {
        let list: Vec<Value> = subs
            .iter()
            .map(|(id, t)| json!({ "id": id, "channelId": channel_id(*t) }))
            .collect();
        let m = json!({ "op": "subscribe", "subscriptions": list }).to_string();
        ws.send(Message::Text(m.into())).unwrap();
    }

    /// Every (subscription, log time, payload) until the server closes.
    fn frames_until_close(ws: &mut Client) -> Vec<(u32, u64, Vec<u8>)> {
        let mut out = Vec::new();
        loop {
            match ws.read() {
                Ok(Message::Binary(b)) => {
                    let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                    let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
                    assert_eq!(b[0], OP_MESSAGE_DATA);
                    out.push((sub, t, b[13..].to_vec()));
                }
                Ok(Message::Close(_)) => {
                    let _ = ws.flush();
                    return out;
                }
                Ok(_) => {}
                Err(tungstenite::Error::ConnectionClosed) => return out,
                Err(e) => panic!("{e}"),
            }
        }
    }

    #[test]
    fn a_late_subscriber_gets_what_it_missed_once_then_the_stream_in_order() {
        let server = Arc::new(LiveServer::bind("127.0.0.1:0".parse().unwrap(), "t").unwrap());
        server.publish(Topic::PlanCurve, 10, b"A");
        let mut ws = connect(server.local_addr());
        // Published after the client registered but before it subscribed; two at one time.
        server.publish(Topic::Tf, 20, b"B");
        server.publish(Topic::Tf, 20, b"B2");
        std::thread::sleep(Duration::from_millis(100));
        subscribe(&mut ws, &[(1, Topic::PlanCurve), (2, Topic::Tf)]);
        std::thread::sleep(Duration::from_millis(100));
        server.publish(Topic::Tf, 30, b"C");
        server.publish(Topic::Tf, 30, b"C2");
        server.publish(Topic::Events, 30, b"E");
        let s = Arc::clone(&server);
        let stop = std::thread::spawn(move || s.shutdown());
        let frames = frames_until_close(&mut ws);
        stop.join().unwrap();
        let of = |sub: u32| -> Vec<(u64, Vec<u8>)> {
            frames
                .iter()
                .filter(|f| f.0 == sub)
                .map(|f| (f.1, f.2.clone()))
                .collect()
        };
        assert_eq!(of(1), [(10, b"A".to_vec())]);
        assert_eq!(
            of(2),
            [
                (20, b"B".to_vec()),
                (20, b"B2".to_vec()),
                (30, b"C".to_vec()),
                (30, b"C2".to_vec())
            ]
        );
        assert_eq!(frames.len(), 5, "nothing of the unsubscribed /events");
        assert_eq!(server.clients_served(), 1);
        assert_eq!(server.dropped(), 0);
    }

    #[test]
    fn shutdown_ends_with_clients_that_stall_their_handshake_or_never_read() {
        let server = Arc::new(LiveServer::bind("127.0.0.1:0".parse().unwrap(), "t").unwrap());
        // Connected, silent: its handshake never completes.
        let _silent = TcpStream::connect(server.local_addr()).unwrap();
        // Subscribed to the images, then never reads: the server's writes fill the socket.
        let mut deaf = connect(server.local_addr());
        subscribe(&mut deaf, &[(1, Topic::CameraImage)]);
        std::thread::sleep(Duration::from_millis(100));
        let image = vec![7u8; 1 << 20];
        for k in 0..64 {
            server.publish(Topic::CameraImage, k, &image);
        }
        assert!(
            server.dropped() > 0,
            "16 MiB at most are queued for a client"
        );
        let (tx, rx) = std::sync::mpsc::channel();
        let s = Arc::clone(&server);
        std::thread::spawn(move || {
            s.shutdown();
            let _ = tx.send(());
        });
        // A hang guard, far above the bound (drain 3 s + one blocked write 2 s).
        assert!(
            rx.recv_timeout(Duration::from_secs(30)).is_ok(),
            "shutdown returned"
        );
        drop(deaf);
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
