//! The page's server (on 127.0.0.1 unless told otherwise): plain HTTP for the bundled page (`/`, `/live.js`), the
//! server's statistics (`GET /stats`) and the page's own (`POST /page-stats`), and a WebSocket
//! (`/ws`) that streams frames. Every viewer has a thread that sends the newest frame when the
//! previous one has gone out: a slow page skips frames (counted) instead of queueing them.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use tungstenite::protocol::{Role, WebSocket};
use tungstenite::{Bytes, Message};

const PAGE: &str = include_str!("../assets/index.html");
const SCRIPT: &str = include_str!("../assets/live.js");

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The port is taken.
    #[error("port {port} on {bind} is in use (choose another with --port)")]
    PortInUse {
        /// The address.
        bind: IpAddr,
        /// The port.
        port: u16,
    },
    /// Another socket error.
    #[error("cannot listen on {bind}:{port}: {error}")]
    Listen {
        /// The address.
        bind: IpAddr,
        /// The port.
        port: u16,
        /// What failed.
        error: std::io::Error,
    },
}

/// What a page reports about itself (frames drawn, its frame rate).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PageStats {
    /// Frames the page has drawn.
    pub shown: u64,
    /// Frames drawn per second over the page's last second.
    pub fps: f64,
}

/// A page's report: which page load it comes from, and its numbers.
#[derive(Debug, Clone, Copy, serde::Deserialize)]
struct PageReport {
    /// A random number the page drew when it loaded.
    id: u64,
    #[serde(flatten)]
    stats: PageStats,
}

/// The newest frame and its sequence number, shared by the viewers' threads.
#[derive(Default)]
struct Latest {
    frame: Mutex<(u64, Option<Bytes>)>,
    changed: Condvar,
}

/// State shared between the session and the server's threads.
#[derive(Default)]
struct Shared {
    latest: Latest,
    /// The first message of every connection (the layout's bones, the camera).
    hello: Mutex<String>,
    /// The session's statistics as JSON, served at /stats.
    stats: Mutex<String>,
    /// The latest report of every page load.
    pages: Mutex<std::collections::HashMap<u64, PageStats>>,
    viewers: AtomicU64,
    skipped: AtomicU64,
    closing: AtomicBool,
    /// Connections being served now (each has a thread), at most [`MAX_CONNECTIONS`].
    connections: AtomicU64,
}

/// Connections served at once; one more is answered 503 and closed, so that a flood of idle
/// connections cannot take a thread each without bound.
pub const MAX_CONNECTIONS: u64 = 256;

/// Page loads whose reports are kept (the ones that drew most).
const MAX_PAGES: usize = 64;

/// How long a viewer may take to accept a frame before it is dropped (a client that never
/// reads holds its thread no longer than this, and never holds the others).
const SEND_TIMEOUT: Duration = Duration::from_secs(5);

/// The shortest time between two frames sent to one viewer: 60 frames/s, as fast as a display
/// refreshes. A session running faster (a replay at full speed) sends each viewer its newest
/// frame at that rate; the others count as skipped. Without it, 32 viewers of a session at 130
/// frames/s cost the session 10 % of its rate on 2 cores in socket writes no page could show.
pub const MIN_SEND_INTERVAL: Duration = Duration::from_micros(16_667);

/// A running server; dropping it stops accepting and ends the viewers' threads.
pub struct Server {
    shared: Arc<Shared>,
    address: SocketAddr,
}

impl Server {
    /// Listens on `bind`:`port` (0: any free port) and serves in background threads.
    /// `hello` is sent to every viewer first.
    pub fn start(bind: IpAddr, port: u16, hello: String) -> Result<Self, ServeError> {
        let listener = TcpListener::bind((bind, port)).map_err(|error| {
            if error.kind() == std::io::ErrorKind::AddrInUse {
                ServeError::PortInUse { bind, port }
            } else {
                ServeError::Listen { bind, port, error }
            }
        })?;
        let address = listener.local_addr().map_err(|error| ServeError::Listen { bind, port, error })?;
        let shared = Arc::new(Shared { hello: Mutex::new(hello), ..Shared::default() });
        let accept = shared.clone();
        std::thread::spawn(move || {
            for stream in listener.incoming() {
                if accept.closing.load(Ordering::Relaxed) {
                    break;
                }
                let Ok(stream) = stream else { continue };
                if accept.connections.fetch_add(1, Ordering::AcqRel) >= MAX_CONNECTIONS {
                    accept.connections.fetch_sub(1, Ordering::AcqRel);
                    let _ = stream.set_write_timeout(Some(Duration::from_millis(100)));
                    let _ =
                        respond(&stream, "503 Service Unavailable", "text/plain", b"too many connections");
                    continue;
                }
                let shared = accept.clone();
                std::thread::spawn(move || {
                    let _ = serve(stream, &shared);
                    shared.connections.fetch_sub(1, Ordering::AcqRel);
                });
            }
        });
        Ok(Self { shared, address })
    }

    /// The address it listens on.
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Makes `frame` the newest; viewers still sending an older one skip to it.
    pub fn publish(&self, frame: Vec<u8>) {
        let latest = &self.shared.latest;
        let mut slot = latest.frame.lock().expect("frame slot");
        slot.0 += 1;
        slot.1 = Some(Bytes::from(frame));
        latest.changed.notify_all();
    }

    /// Replaces the JSON served at /stats.
    pub fn set_stats(&self, json: String) {
        *self.shared.stats.lock().expect("stats") = json;
    }

    /// What the page that drew the most frames last reported (of every page load so far).
    pub fn page_stats(&self) -> PageStats {
        self.shared
            .pages
            .lock()
            .expect("page stats")
            .values()
            .copied()
            .max_by_key(|p| p.shown)
            .unwrap_or_default()
    }

    /// Viewers connected now.
    pub fn viewers(&self) -> u64 {
        self.shared.viewers.load(Ordering::Relaxed)
    }

    /// Frames viewers skipped because they were still sending an older one.
    pub fn skipped(&self) -> u64 {
        self.shared.skipped.load(Ordering::Relaxed)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shared.closing.store(true, Ordering::Relaxed);
        self.shared.latest.changed.notify_all();
        // Wakes the accept loop so that it sees `closing`.
        let _ = TcpStream::connect_timeout(&self.address, Duration::from_millis(200));
    }
}

/// A request's method, path, headers and body.
struct Request {
    method: String,
    path: String,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Request {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }
}

/// The largest request head read (request line and headers).
const MAX_HEAD: u64 = 16 * 1024;

/// Reads one request (head at most [`MAX_HEAD`] bytes, a longer line included; body at most
/// 64 KiB). A malformed or oversized request is an `InvalidData` error.
fn read_request(stream: &TcpStream) -> std::io::Result<Request> {
    let bad = |m: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, m.to_string());
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut head = (&mut reader).take(MAX_HEAD);
    let mut line = String::new();
    let read_line = |head: &mut std::io::Take<&mut BufReader<TcpStream>>, line: &mut String| {
        line.clear();
        match head.read_line(line) {
            Ok(_) if !line.ends_with('\n') => Err(bad("request head too large, or cut off")),
            Ok(_) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::InvalidData => Err(bad("request head is not UTF-8")),
            Err(e) => Err(e),
        }
    };
    read_line(&mut head, &mut line)?;
    let mut parts = line.split_whitespace();
    let (method, path) = (parts.next().ok_or_else(|| bad("empty request"))?, parts.next().unwrap_or("/"));
    let (method, path) = (method.to_string(), path.to_string());
    let mut headers = Vec::new();
    loop {
        read_line(&mut head, &mut line)?;
        let l = line.trim_end();
        if l.is_empty() {
            break;
        }
        if let Some((k, v)) = l.split_once(':') {
            headers.push((k.trim().to_string(), v.trim().to_string()));
        }
    }
    let mut request = Request { method, path, headers, body: Vec::new() };
    let length: usize = request.header("content-length").and_then(|v| v.parse().ok()).unwrap_or(0);
    if length > 64 * 1024 {
        return Err(bad("request body too large"));
    }
    request.body.resize(length, 0);
    reader.read_exact(&mut request.body)?;
    Ok(request)
}

fn respond(mut stream: &TcpStream, status: &str, kind: &str, body: &[u8]) -> std::io::Result<()> {
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes())?;
    stream.write_all(body)
}

fn serve(stream: TcpStream, shared: &Shared) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    stream.set_write_timeout(Some(SEND_TIMEOUT))?;
    let request = match read_request(&stream) {
        Ok(r) => r,
        Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
            return respond(&stream, "400 Bad Request", "text/plain", e.to_string().as_bytes());
        }
        Err(e) => return Err(e),
    };
    let path = request.path.split('?').next().unwrap_or("/");
    match (request.method.as_str(), path) {
        ("GET", "/") | ("GET", "/index.html") => {
            respond(&stream, "200 OK", "text/html; charset=utf-8", PAGE.as_bytes())
        }
        ("GET", "/live.js") => {
            respond(&stream, "200 OK", "text/javascript; charset=utf-8", SCRIPT.as_bytes())
        }
        ("GET", "/stats") => {
            let stats = shared.stats.lock().expect("stats").clone();
            respond(&stream, "200 OK", "application/json", stats.as_bytes())
        }
        ("POST", "/page-stats") => match serde_json::from_slice::<PageReport>(&request.body) {
            Ok(p) => {
                let mut pages = shared.pages.lock().expect("page stats");
                if pages.len() >= MAX_PAGES && !pages.contains_key(&p.id) {
                    // Bounded: the report of the page load that drew least makes room.
                    let least = pages.iter().min_by_key(|(_, s)| s.shown).map(|(id, _)| *id);
                    least.map(|id| pages.remove(&id));
                }
                pages.insert(p.id, p.stats);
                drop(pages);
                respond(&stream, "204 No Content", "text/plain", b"")
            }
            Err(e) => respond(&stream, "400 Bad Request", "text/plain", e.to_string().as_bytes()),
        },
        ("GET", "/ws") => match request.header("sec-websocket-key") {
            Some(key) if request.header("upgrade").is_some_and(|u| u.eq_ignore_ascii_case("websocket")) => {
                let accept = tungstenite::handshake::derive_accept_key(key.as_bytes());
                let head = format!(
                    "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: {accept}\r\n\r\n"
                );
                (&stream).write_all(head.as_bytes())?;
                stream.set_read_timeout(None)?;
                stream.set_nodelay(true)?;
                stream_frames(WebSocket::from_raw_socket(stream, Role::Server, None), shared);
                Ok(())
            }
            _ => respond(&stream, "400 Bad Request", "text/plain", b"a WebSocket upgrade is expected here"),
        },
        _ => respond(&stream, "404 Not Found", "text/plain", b"not found"),
    }
}

/// Sends the hello, then each newest frame, until the viewer leaves or the server closes.
fn stream_frames(mut ws: WebSocket<TcpStream>, shared: &Shared) {
    shared.viewers.fetch_add(1, Ordering::Relaxed);
    let hello = shared.hello.lock().expect("hello").clone();
    let mut sent = 0u64;
    let mut last_send: Option<Instant> = None;
    if ws.send(Message::text(hello)).is_ok() {
        loop {
            if let Some(t) = last_send {
                std::thread::sleep((t + MIN_SEND_INTERVAL).saturating_duration_since(Instant::now()));
            }
            let frame = {
                let latest = &shared.latest;
                let mut slot = latest.frame.lock().expect("frame slot");
                while slot.0 == sent && !shared.closing.load(Ordering::Relaxed) {
                    slot =
                        latest.changed.wait_timeout(slot, Duration::from_millis(500)).expect("frame slot").0;
                }
                if shared.closing.load(Ordering::Relaxed) {
                    break;
                }
                if sent > 0 && slot.0 > sent + 1 {
                    shared.skipped.fetch_add(slot.0 - sent - 1, Ordering::Relaxed);
                }
                sent = slot.0;
                slot.1.clone()
            };
            let Some(frame) = frame else { continue };
            last_send = Some(Instant::now());
            if ws.send(Message::Binary(frame)).is_err() {
                break;
            }
        }
    }
    let _ = ws.close(None);
    let _ = ws.flush();
    shared.viewers.fetch_sub(1, Ordering::Relaxed);
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::Ipv4Addr;

    fn get(address: SocketAddr, path: &str) -> String {
        let mut s = TcpStream::connect(address).unwrap();
        write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        let mut out = String::new();
        s.read_to_string(&mut out).unwrap();
        out
    }

    #[test]
    fn serves_the_page_stats_and_frames_and_refuses_a_taken_port() {
        let server = Server::start(Ipv4Addr::LOCALHOST.into(), 0, r#"{"hello":1}"#.into()).unwrap();
        let a = server.address();
        assert!(get(a, "/").contains("<canvas"));
        assert!(get(a, "/live.js").contains("WebSocket"));
        server.set_stats(r#"{"frames":3}"#.into());
        assert!(get(a, "/stats").ends_with(r#"{"frames":3}"#));
        assert!(get(a, "/nothing").starts_with("HTTP/1.1 404"));
        let post = |body: &str| {
            let mut s = TcpStream::connect(a).unwrap();
            write!(s, "POST /page-stats HTTP/1.1\r\nContent-Length: {}\r\n\r\n{body}", body.len()).unwrap();
            let mut out = String::new();
            s.read_to_string(&mut out).unwrap();
            out
        };
        assert!(post(r#"{"id":1,"shown":12,"fps":29.5}"#).starts_with("HTTP/1.1 204"));
        // A later page that drew less does not hide the one that drew most.
        post(r#"{"id":2,"shown":2,"fps":0.0}"#);
        assert_eq!(server.page_stats(), PageStats { shown: 12, fps: 29.5 });
        assert!(post("{").starts_with("HTTP/1.1 400"));

        let (mut ws, _) = tungstenite::connect(format!("ws://{a}/ws")).unwrap();
        assert_eq!(ws.read().unwrap(), Message::text(r#"{"hello":1}"#));
        server.publish(vec![1, 2, 3]);
        assert_eq!(ws.read().unwrap(), Message::Binary(Bytes::from(vec![1u8, 2, 3])));
        assert_eq!(server.viewers(), 1);

        match Server::start(Ipv4Addr::LOCALHOST.into(), a.port(), String::new()) {
            Err(e @ ServeError::PortInUse { .. }) => assert!(e.to_string().contains(&a.port().to_string())),
            other => panic!("{:?}", other.err()),
        }
    }

    /// Malformed traffic is refused and the server goes on: a request that is not a WebSocket
    /// upgrade, a 1 MB request line, path traversal plain and percent-encoded, garbage after an
    /// upgrade, 2,000 connect/disconnect cycles (scripts/live-soak.sh runs 10,000).
    #[test]
    fn malformed_traffic_is_refused_and_the_server_goes_on() {
        let server = Server::start(Ipv4Addr::LOCALHOST.into(), 0, "{}".into()).unwrap();
        let a = server.address();
        assert!(get(a, "/ws").starts_with("HTTP/1.1 400"), "not an upgrade");
        let mut s = TcpStream::connect(a).unwrap();
        let long = format!("GET /{} HTTP/1.1\r\n\r\n", "a".repeat(1 << 20));
        let _ = s.write_all(long.as_bytes()); // the server may close before all of it is sent
        let mut out = String::new();
        let _ = s.read_to_string(&mut out);
        assert!(out.starts_with("HTTP/1.1 400") || out.is_empty(), "{}", &out[..out.len().min(80)]);
        for path in
            ["/../../etc/passwd", "/%2e%2e/%2e%2e/etc/passwd", "/..%2f..%2fetc%2fpasswd", "//etc/passwd"]
        {
            assert!(get(a, path).starts_with("HTTP/1.1 404"), "{path}");
        }
        // A viewer that sends garbage frames (bad mask, absurd lengths) is not read from.
        let (mut ws, _) = tungstenite::connect(format!("ws://{a}/ws")).unwrap();
        ws.read().unwrap();
        ws.get_mut().write_all(&[0x82, 0x7f, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 1, 2]).unwrap();
        // The short form of the soak script's 10,000 cycles.
        for _ in 0..2_000 {
            drop(TcpStream::connect(a).unwrap());
        }
        server.publish(vec![7]);
        assert_eq!(ws.read().unwrap(), Message::Binary(Bytes::from(vec![7u8])));
        assert!(get(a, "/").contains("<canvas"), "still serving");
        let t0 = std::time::Instant::now();
        while server.shared.connections.load(Ordering::Acquire) > 1 {
            assert!(t0.elapsed() < Duration::from_secs(20), "closed connections are released");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// 32 viewers at once each get the frames; one that never reads stalls none of them.
    #[test]
    fn thirty_two_viewers_get_frames_and_a_stuck_one_stalls_nobody() {
        let server = Server::start(Ipv4Addr::LOCALHOST.into(), 0, "{}".into()).unwrap();
        let a = server.address();
        // Connected, upgraded, never read: its socket buffers fill and its sends block.
        let (stuck, _) = tungstenite::connect(format!("ws://{a}/ws")).unwrap();
        let viewers: Vec<_> = (0..32)
            .map(|_| {
                let (mut ws, _) = tungstenite::connect(format!("ws://{a}/ws")).unwrap();
                ws.read().unwrap();
                std::thread::spawn(move || {
                    let mut got = 0u32;
                    loop {
                        match ws.read() {
                            Ok(Message::Binary(b)) if b[0] == 255 => return got + 1,
                            Ok(Message::Binary(_)) => got += 1,
                            Ok(_) => {}
                            Err(e) => panic!("viewer: {e}"),
                        }
                    }
                })
            })
            .collect();
        let t0 = std::time::Instant::now();
        while server.viewers() < 33 {
            assert!(t0.elapsed() < Duration::from_secs(5));
            std::thread::sleep(Duration::from_millis(5));
        }
        // 300 frames of 64 KiB at 100 frames/s, then the last one.
        for k in 0..300u32 {
            let mut frame = vec![(k % 200) as u8; 64 * 1024];
            frame[0] = (k % 200) as u8;
            server.publish(frame);
            std::thread::sleep(Duration::from_millis(10));
        }
        server.publish(vec![255; 16]);
        let mut counts: Vec<u32> = viewers.into_iter().map(|v| v.join().unwrap()).collect();
        counts.sort_unstable();
        eprintln!("frames per viewer of 301: min {}, median {}", counts[0], counts[16]);
        // At most one frame per MIN_SEND_INTERVAL to each: about 180 of the 301 in 3 s.
        assert!(counts[0] >= 100, "a viewer got {} of 301 frames at 100 frames/s", counts[0]);
        assert!(counts[31] <= 3 * 60 + 10, "a viewer got {} frames in 3 s, over 60 frames/s", counts[31]);
        drop(stuck);
    }
}
