//! Page clients for load and soak measurements of a running `handtree live` session
//! (`scripts/live-load.sh`, `scripts/live-soak.sh`): COUNT WebSocket viewers read the session's
//! frames for SECONDS, as the page does, and one line of JSON says what each saw: frames, frames/s
//! and the longest gap between two frames (a stall), min / median / max over the viewers.
//! Connects only to the address given (127.0.0.1 in the scripts); waits up to 120 s for the
//! session to start serving.
//!
//! ```text
//! cargo run --release -p handtree-live --example viewers -- 127.0.0.1:8000 32 20
//! ```

use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// What one viewer saw.
struct Seen {
    frames: u64,
    seconds: f64,
    longest_gap_ms: f64,
}

fn connect(address: SocketAddr) -> WebSocket<MaybeTlsStream<TcpStream>> {
    let t0 = Instant::now();
    loop {
        match tungstenite::connect(format!("ws://{address}/ws")) {
            Ok((ws, _)) => return ws,
            Err(e) if t0.elapsed() < Duration::from_secs(120) => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(e) => {
                eprintln!("error: ws://{address}/ws: {e}");
                std::process::exit(2);
            }
        }
    }
}

/// Reads frames until `until`; the gaps count from the first frame.
fn watch(mut ws: WebSocket<MaybeTlsStream<TcpStream>>, until: Instant) -> Seen {
    if let MaybeTlsStream::Plain(s) = ws.get_ref() {
        let _ = s.set_read_timeout(Some(Duration::from_millis(250)));
    }
    let (mut frames, mut first, mut last, mut gap) = (0u64, None::<Instant>, None::<Instant>, Duration::ZERO);
    while Instant::now() < until {
        match ws.read() {
            Ok(Message::Binary(_)) => {
                let now = Instant::now();
                first.get_or_insert(now);
                if let Some(l) = last {
                    gap = gap.max(now - l);
                }
                last = Some(now);
                frames += 1;
            }
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(_) => break,
        }
    }
    let seconds = match (first, last) {
        (Some(a), Some(b)) => (b - a).as_secs_f64(),
        _ => 0.0,
    };
    let _ = ws.close(None);
    Seen { frames, seconds, longest_gap_ms: gap.as_secs_f64() * 1e3 }
}

/// min, median, max of `v`.
fn spread(mut v: Vec<f64>) -> [f64; 3] {
    v.sort_by(f64::total_cmp);
    [v[0], v[v.len() / 2], v[v.len() - 1]]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: viewers ADDRESS:PORT COUNT SECONDS";
    let (Some(address), Some(count), Some(seconds)) = (
        args.first().and_then(|a| a.parse::<SocketAddr>().ok()),
        args.get(1).and_then(|c| c.parse::<usize>().ok()).filter(|&c| (1..=256).contains(&c)),
        args.get(2).and_then(|s| s.parse::<f64>().ok()).filter(|s| s.is_finite() && *s > 0.0),
    ) else {
        eprintln!("{usage} (COUNT 1 to 256)");
        std::process::exit(2);
    };
    // Every viewer connected before any watch starts, so they watch the same stretch.
    let sockets: Vec<_> = (0..count).map(|_| connect(address)).collect();
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    let seen: Vec<Seen> = std::thread::scope(|s| {
        let handles: Vec<_> = sockets.into_iter().map(|ws| s.spawn(move || watch(ws, until))).collect();
        handles.into_iter().map(|h| h.join().expect("viewer thread")).collect()
    });
    let frames = spread(seen.iter().map(|s| s.frames as f64).collect());
    let fps = spread(
        seen.iter().map(|s| if s.seconds > 0.0 { (s.frames - 1) as f64 / s.seconds } else { 0.0 }).collect(),
    );
    let gaps = spread(seen.iter().map(|s| s.longest_gap_ms).collect());
    println!(
        "{}",
        serde_json::json!({
            "viewers": count, "seconds": seconds,
            "frames_min_median_max": frames, "fps_min_median_max": fps,
            "longest_gap_ms_min_median_max": gaps,
        })
    );
}
