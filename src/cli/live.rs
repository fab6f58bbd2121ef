//! `run --live`: a scope in the browser. A small HTTP server (tiny_http) on a loopback address
//! serves one self-contained page (`live.html`: plain canvas, inline script, no network) and
//! streams the run's samples to it as Server-Sent Events.
//!
//! Several viewers may watch. Each has its own bounded queue ([`CLIENT_QUEUE`] events): a
//! viewer that falls that far behind is dropped (its browser reconnects and is sent the history
//! again), so a slow or closed tab never stalls the run and is never buffered without bound.
//! The page's Stop button posts to `/stop`, which calls the run's stop (the one Ctrl-C sets).

use std::collections::VecDeque;
use std::io::Write;
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The page, served at `/`.
const PAGE: &str = include_str!("live.html");

/// Events a viewer may have waiting before it is dropped (5 s of 50 Hz telemetry).
pub const CLIENT_QUEUE: usize = 256;

/// Samples kept for a viewer that connects late (the page shows the last 10 s by default).
const HISTORY: usize = 30_000;

/// How long the end of a run waits for the viewers to be sent its verdict.
const FLUSH_WAIT: Duration = Duration::from_secs(2);

/// One panel of the page: its axis label and the traces it draws.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PanelSpec {
    /// The y axis label, with its unit.
    pub label: String,
    /// The traces' names, in the order of a sample's values for this panel.
    pub traces: Vec<String>,
}

/// What the page draws: a title and panels. A sample carries one value per trace, panel by
/// panel.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Layout {
    /// The page's title (what runs, on what).
    pub title: String,
    /// The panels, top down.
    pub panels: Vec<PanelSpec>,
}

impl Layout {
    fn trace_count(&self) -> usize {
        self.panels.iter().map(|p| p.traces.len()).sum()
    }
}

/// The address `--live` takes: loopback only, `127.0.0.1:0` (a free port) by default.
pub fn parse_addr(text: &str) -> Result<SocketAddr, String> {
    let addr: SocketAddr = text.parse().map_err(|_| {
        format!("--live {text:?}: not an address (give HOST:PORT, e.g. 127.0.0.1:8080 or 127.0.0.1:0 for a free port)")
    })?;
    let loopback = match addr.ip() {
        IpAddr::V4(v4) => v4.is_loopback(),
        IpAddr::V6(v6) => v6.is_loopback(),
    };
    if !loopback {
        return Err(format!(
            "--live {text}: the scope serves only this machine (its Stop button stops the \
             robot): give a loopback address such as 127.0.0.1:{}",
            addr.port()
        ));
    }
    Ok(addr)
}

struct Client {
    tx: SyncSender<Arc<str>>,
}

#[derive(Default)]
struct State {
    meta: Option<Arc<str>>,
    history: VecDeque<Arc<str>>,
    end: Option<Arc<str>>,
    clients: Vec<Client>,
    /// Viewers dropped for falling behind.
    dropped: usize,
    closed: bool,
}

struct Hub {
    state: Mutex<State>,
    /// Viewer threads still writing.
    writers: AtomicUsize,
    stop: Box<dyn Fn() + Send + Sync>,
}

impl Hub {
    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sends an event to every viewer; a viewer whose queue is full is dropped.
    fn broadcast(&self, state: &mut State, event: &Arc<str>) {
        let before = state.clients.len();
        state
            .clients
            .retain(|c| match c.tx.try_send(event.clone()) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => false,
            });
        state.dropped += before - state.clients.len();
    }
}

/// The running scope. Dropping it stops the server.
pub struct Live {
    url: String,
    hub: Arc<Hub>,
    server: Arc<tiny_http::Server>,
    thread: Option<JoinHandle<()>>,
    layout: Layout,
}

impl Live {
    /// Serves the page on `addr`; `stop` is what the page's Stop button does.
    pub fn start(
        addr: SocketAddr,
        layout: Layout,
        stop: Box<dyn Fn() + Send + Sync>,
    ) -> anyhow::Result<Live> {
        let server = tiny_http::Server::http(addr).map_err(|e| {
            let busy = e
                .downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::AddrInUse);
            if busy {
                anyhow::anyhow!(
                    "--live {addr}: the port is in use; give another, or --live {}:0 for a free one",
                    addr.ip()
                )
            } else {
                anyhow::anyhow!("--live {addr}: cannot serve the scope there: {e}")
            }
        })?;
        let bound = server
            .server_addr()
            .to_ip()
            .ok_or_else(|| anyhow::anyhow!("--live {addr}: not an IP address"))?;
        let url = match bound.ip() {
            IpAddr::V6(ip) => format!("http://[{ip}]:{}/", bound.port()),
            IpAddr::V4(ip) => format!("http://{ip}:{}/", bound.port()),
        };
        let server = Arc::new(server);
        let hub = Arc::new(Hub {
            state: Mutex::new(State::default()),
            writers: AtomicUsize::new(0),
            stop,
        });
        let meta: Arc<str> = event("meta", &serde_json::to_string(&layout)?).into();
        hub.lock().meta = Some(meta);
        // The Host a browser sends for this page: anything else (a web page that rebound its
        // own name to this machine's loopback, say) is refused.
        let hosts = vec![
            url.trim_start_matches("http://")
                .trim_end_matches('/')
                .to_string(),
            format!("localhost:{}", bound.port()),
        ];
        let thread = {
            let server = server.clone();
            let hub = hub.clone();
            std::thread::Builder::new()
                .name("live-scope".into())
                .spawn(move || serve(&server, &hub, &hosts))?
        };
        Ok(Live {
            url,
            hub,
            server,
            thread: Some(thread),
            layout,
        })
    }

    /// The page's address.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Sends one sample: its time, one value per trace (in the layout's order; a non-finite
    /// value is a gap), and the program's phase when it reports one.
    pub fn sample(&self, t_s: f64, values: &[f64], phase: Option<&str>) {
        debug_assert_eq!(values.len(), self.layout.trace_count());
        let v: Vec<Option<f64>> = values.iter().map(|x| x.is_finite().then_some(*x)).collect();
        let data = serde_json::json!({ "t": t_s, "v": v, "phase": phase });
        let ev: Arc<str> = event("sample", &data.to_string()).into();
        let mut state = self.hub.lock();
        if state.history.len() == HISTORY {
            state.history.pop_front();
        }
        state.history.push_back(ev.clone());
        self.hub.broadcast(&mut state, &ev);
    }

    /// Sends the run's end (its verdict and figures, or why it stopped) and waits, a little,
    /// for the viewers to get it; then the server closes their streams.
    pub fn finish(&self, outcome: &str, lines: &[String]) {
        let data = serde_json::json!({ "outcome": outcome, "lines": lines });
        let ev: Arc<str> = event("end", &data.to_string()).into();
        {
            let mut state = self.hub.lock();
            state.end = Some(ev.clone());
            self.hub.broadcast(&mut state, &ev);
            state.closed = true;
            // Dropping the senders ends each viewer's stream once it has written its queue.
            state.clients.clear();
        }
        let deadline = Instant::now() + FLUSH_WAIT;
        while self.hub.writers.load(Ordering::SeqCst) > 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits until a viewer is connected, at most `limit`; whether one is.
    pub fn wait_for_viewer(&self, limit: Duration) -> bool {
        let deadline = Instant::now() + limit;
        while self.hub.writers.load(Ordering::SeqCst) == 0 {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        true
    }

    /// Viewers dropped so far for falling behind.
    pub fn dropped(&self) -> usize {
        self.hub.lock().dropped
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        self.hub.lock().clients.clear();
        self.server.unblock();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One Server-Sent Event (its data on one line: JSON has no raw newlines).
fn event(name: &str, data: &str) -> String {
    format!("event: {name}\ndata: {data}\n\n")
}

fn serve(server: &tiny_http::Server, hub: &Arc<Hub>, hosts: &[String]) {
    for request in server.incoming_requests() {
        let path = request.url().split('?').next().unwrap_or("").to_string();
        let method = request.method().clone();
        let host_ok = request
            .headers()
            .iter()
            .find(|h| h.field.equiv("Host"))
            .is_some_and(|h| {
                hosts
                    .iter()
                    .any(|ok| h.value.as_str().eq_ignore_ascii_case(ok))
            });
        if !host_ok {
            let _ = request.respond(
                tiny_http::Response::from_string(format!(
                    "this page is served as http://{}/ only\n",
                    hosts[0]
                ))
                .with_status_code(403),
            );
            continue;
        }
        let result = match (method, path.as_str()) {
            (tiny_http::Method::Get, "/") | (tiny_http::Method::Get, "/index.html") => {
                let header = tiny_http::Header::from_bytes(
                    &b"Content-Type"[..],
                    &b"text/html; charset=utf-8"[..],
                )
                .expect("a valid header");
                request.respond(tiny_http::Response::from_string(PAGE).with_header(header))
            }
            (tiny_http::Method::Get, "/events") => {
                stream(request, hub);
                Ok(())
            }
            (tiny_http::Method::Post, "/stop") => {
                (hub.stop)();
                request.respond(tiny_http::Response::from_string("stopping\n"))
            }
            (_, "/stop") => request.respond(
                tiny_http::Response::from_string("POST /stop stops the run\n")
                    .with_status_code(405),
            ),
            _ => request
                .respond(tiny_http::Response::from_string("not found\n").with_status_code(404)),
        };
        // A viewer that went away mid-response is no concern of the run's.
        let _ = result;
    }
}

/// Starts a viewer's stream: the layout and the history first, then the live events from its
/// own bounded queue, on a thread of its own.
fn stream(request: tiny_http::Request, hub: &Arc<Hub>) {
    let (tx, rx) = sync_channel::<Arc<str>>(CLIENT_QUEUE);
    let backlog: Vec<Arc<str>> = {
        let mut state = hub.lock();
        let mut backlog: Vec<Arc<str>> = state.meta.iter().cloned().collect();
        backlog.extend(state.history.iter().cloned());
        if let Some(end) = &state.end {
            backlog.push(end.clone());
        }
        if !state.closed {
            state.clients.push(Client { tx });
        }
        backlog
    };
    hub.writers.fetch_add(1, Ordering::SeqCst);
    let hub = hub.clone();
    let spawned = std::thread::Builder::new()
        .name("live-viewer".into())
        .spawn(move || {
            let _ = write_stream(request.into_writer(), &backlog, &rx);
            hub.writers.fetch_sub(1, Ordering::SeqCst);
        });
    if spawned.is_err() {
        // No thread for it: the viewer's request is dropped (and its queue with it).
    }
}

fn write_stream(
    mut out: Box<dyn Write + Send>,
    backlog: &[Arc<str>],
    rx: &Receiver<Arc<str>>,
) -> std::io::Result<()> {
    out.write_all(
        b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-cache\r\n\
          Connection: close\r\n\r\nretry: 1000\n\n",
    )?;
    for ev in backlog {
        out.write_all(ev.as_bytes())?;
    }
    out.flush()?;
    while let Ok(ev) = rx.recv() {
        out.write_all(ev.as_bytes())?;
        // Whatever else is queued goes in the same write.
        while let Ok(more) = rx.try_recv() {
            out.write_all(more.as_bytes())?;
        }
        out.flush()?;
    }
    Ok(())
}

/// Starts the user's browser on `url` (`$BROWSER`, else the desktop's opener); says so when
/// there is none.
pub fn open_browser(url: &str) {
    let browser = std::env::var("BROWSER")
        .ok()
        .filter(|b| !b.trim().is_empty());
    let opener = browser.unwrap_or_else(|| {
        if cfg!(target_os = "macos") {
            "open".to_string()
        } else if cfg!(windows) {
            "explorer".to_string()
        } else {
            "xdg-open".to_string()
        }
    });
    match std::process::Command::new(&opener)
        .arg(url)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
    {
        Ok(_) => {}
        Err(e) => eprintln!(
            "note: --open: could not start a browser ({opener}: {e}); open {url} yourself"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader, Read};
    use std::sync::atomic::AtomicBool;

    fn layout() -> Layout {
        Layout {
            title: "test".into(),
            panels: vec![PanelSpec {
                label: "x".into(),
                traces: vec!["a".into(), "b".into()],
            }],
        }
    }

    fn get(url: &str, path: &str) -> std::net::TcpStream {
        let addr = url.trim_start_matches("http://").trim_end_matches('/');
        let mut s = std::net::TcpStream::connect(addr).unwrap();
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        s
    }

    #[test]
    fn only_loopback_addresses_are_served() {
        assert!(parse_addr("127.0.0.1:0").is_ok());
        assert!(parse_addr("[::1]:8080").is_ok());
        let e = parse_addr("0.0.0.0:8080").unwrap_err();
        assert!(e.contains("0.0.0.0:8080") && e.contains("loopback"), "{e}");
        let e = parse_addr("localhost").unwrap_err();
        assert!(e.contains("\"localhost\""), "{e}");
    }

    #[test]
    fn a_viewer_gets_the_layout_the_history_and_the_end() {
        let live = Live::start(
            parse_addr("127.0.0.1:0").unwrap(),
            layout(),
            Box::new(|| {}),
        )
        .unwrap();
        live.sample(0.0, &[1.0, f64::NAN], Some("calibrating"));
        let s = get(live.url(), "/events");
        let mut lines = BufReader::new(s);
        let mut text = String::new();
        // Headers, retry, meta, the first sample (the history).
        while !text.contains("\"t\":0.0") {
            let mut line = String::new();
            assert!(
                lines.read_line(&mut line).unwrap() > 0,
                "ended early: {text}"
            );
            text.push_str(&line);
        }
        assert!(text.contains("text/event-stream"), "{text}");
        assert!(
            text.contains("event: meta\ndata: {\"title\":\"test\""),
            "{text}"
        );
        assert!(
            text.contains("{\"phase\":\"calibrating\",\"t\":0.0,\"v\":[1.0,null]}"),
            "a NaN is a gap: {text}"
        );
        live.sample(0.02, &[2.0, 3.0], None);
        live.finish("stayed up", &["verdict ok".to_string()]);
        let mut rest = String::new();
        lines.read_to_string(&mut rest).unwrap();
        assert!(rest.contains("\"t\":0.02,\"v\":[2.0,3.0]"), "{rest}");
        assert!(
            rest.contains(
                "event: end\ndata: {\"lines\":[\"verdict ok\"],\"outcome\":\"stayed up\"}"
            ),
            "{rest}"
        );
    }

    #[test]
    fn a_viewer_that_reads_nothing_is_dropped_and_never_stalls_the_run() {
        let live = Live::start(
            parse_addr("127.0.0.1:0").unwrap(),
            layout(),
            Box::new(|| {}),
        )
        .unwrap();
        // A viewer that never reads: its socket buffers fill, then its queue, then it is dropped.
        let _stalled = get(live.url(), "/events");
        let padding = vec![1.0e300_f64; 2];
        let mut n = 0;
        while live.dropped() == 0 {
            live.sample(n as f64, &padding, Some("balancing"));
            n += 1;
            assert!(n < 10_000_000, "never dropped");
        }
        assert_eq!(live.dropped(), 1);
        // Dropped for a full queue (its socket's buffers full first), not for going away.
        assert!(n > CLIENT_QUEUE, "dropped after {n} samples");
        // The history is bounded too.
        assert!(live.hub.lock().history.len() <= HISTORY);
        // A new viewer still gets the stream.
        let fresh = get(live.url(), "/events");
        live.finish("done", &[]);
        let mut text = String::new();
        BufReader::new(fresh).read_to_string(&mut text).unwrap();
        assert!(
            text.contains("event: end"),
            "{}",
            &text[text.len().saturating_sub(200)..]
        );
    }

    #[test]
    fn stop_is_a_post_and_calls_the_runs_stop() {
        let flag = Arc::new(AtomicBool::new(false));
        let set = flag.clone();
        let live = Live::start(
            parse_addr("127.0.0.1:0").unwrap(),
            layout(),
            Box::new(move || set.store(true, Ordering::SeqCst)),
        )
        .unwrap();
        let mut reply = String::new();
        get(live.url(), "/stop")
            .read_to_string(&mut reply)
            .unwrap_or(0);
        assert!(reply.starts_with("HTTP/1.1 405"), "{reply}");
        assert!(
            !flag.load(Ordering::SeqCst),
            "a GET (a prefetch) must not stop the robot"
        );
        let addr = live
            .url()
            .trim_start_matches("http://")
            .trim_end_matches('/')
            .to_string();
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        write!(
            s,
            "POST /stop HTTP/1.1\r\nHost: {addr}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        let mut reply = String::new();
        s.read_to_string(&mut reply).unwrap();
        assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
        assert!(flag.load(Ordering::SeqCst));
        // A request for another host name (a rebound web page's) is refused, Stop included.
        let flag_before = flag.load(Ordering::SeqCst);
        flag.store(false, Ordering::SeqCst);
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        write!(s, "POST /stop HTTP/1.1\r\nHost: evil.example:{}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n", addr.rsplit(':').next().unwrap()).unwrap();
        let mut reply = String::new();
        s.read_to_string(&mut reply).unwrap();
        assert!(reply.starts_with("HTTP/1.1 403"), "{reply}");
        assert!(flag_before && !flag.load(Ordering::SeqCst));
        let mut page = String::new();
        get(live.url(), "/").read_to_string(&mut page).unwrap_or(0);
        assert!(
            page.contains("<canvas") && !page.contains("http://") && !page.contains("https://"),
            "the page is self-contained: no external resource"
        );
    }
}
