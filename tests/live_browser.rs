//! `run --brick … --live` watched in a real browser (issue 19): headless Chromium, driven over
//! the DevTools protocol on a pipe (`--remote-debugging-pipe`: NUL-terminated JSON on fds 3 and
//! 4), loads the page while the deployed program balances the served virtual robot; the test
//! reads the page's data, screenshots its plot and presses its Stop button.
//!
//! Chromium is found at `$CHROMIUM` or `/usr/bin/chromium` (Debian's `chromium` package); the
//! program is compiled with nbc.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod common;

use common::{nxtbal_in as nxtbal, run_json, KillOnDrop};

fn chromium() -> PathBuf {
    let path = std::env::var_os("CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    assert!(
        path.is_file(),
        "no chromium at {} (apt-get install -y --no-install-recommends chromium, or set \
         $CHROMIUM)",
        path.display()
    );
    path
}

/// A browser under the DevTools protocol, over its pipe.
struct Browser {
    to: std::fs::File,
    from: Receiver<serde_json::Value>,
    next_id: u64,
    child: Child,
    _profile: tempfile::TempDir,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A pipe whose two ends are close-on-exec and above fd 9 (so that putting the child's ends on
/// 3 and 4 cannot overwrite one another).
fn pipe() -> (i32, i32) {
    let mut fds = [0i32; 2];
    // SAFETY: plain syscalls on descriptors this test owns.
    unsafe {
        assert_eq!(libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC), 0);
        let high = fds.map(|fd| {
            let h = libc::fcntl(fd, libc::F_DUPFD_CLOEXEC, 10);
            libc::close(fd);
            h
        });
        assert!(high.iter().all(|&fd| fd >= 10));
        (high[0], high[1])
    }
}

impl Browser {
    fn launch() -> Browser {
        let profile = tempfile::tempdir().unwrap();
        let (child_reads, we_write) = pipe();
        let (we_read, child_writes) = pipe();
        let mut cmd = Command::new(chromium());
        cmd.args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--remote-debugging-pipe",
            "--window-size=1280,900",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg("about:blank")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null());
        // SAFETY: only async-signal-safe calls (dup2) between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                if libc::dup2(child_reads, 3) < 0 || libc::dup2(child_writes, 4) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd.spawn().expect("chromium starts");
        // SAFETY: these descriptors are ours; the child has its copies.
        let (to, from) = unsafe {
            libc::close(child_reads);
            libc::close(child_writes);
            use std::os::fd::FromRawFd;
            (
                std::fs::File::from_raw_fd(we_write),
                std::fs::File::from_raw_fd(we_read),
            )
        };
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            let mut from = BufReader::new(from);
            loop {
                let mut message = Vec::new();
                match from.read_until(0, &mut message) {
                    Ok(0) | Err(_) => return,
                    Ok(_) => {
                        message.pop();
                        if let Ok(v) = serde_json::from_slice(&message)
                            && tx.send(v).is_err()
                        {
                            return;
                        }
                    }
                }
            }
        });
        Browser {
            to,
            from: rx,
            next_id: 1,
            child,
            _profile: profile,
        }
    }

    /// Sends a command (to the page's session, if given) and returns its result.
    fn call(
        &mut self,
        session: Option<&str>,
        method: &str,
        params: serde_json::Value,
    ) -> serde_json::Value {
        let id = self.next_id;
        self.next_id += 1;
        let mut message = serde_json::json!({ "id": id, "method": method, "params": params });
        if let Some(s) = session {
            message["sessionId"] = serde_json::json!(s);
        }
        let mut bytes = serde_json::to_vec(&message).unwrap();
        bytes.push(0);
        self.to.write_all(&bytes).unwrap();
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let reply = self
                .from
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("chromium did not answer {method}"));
            if reply["id"] == id {
                if let Some(e) = reply.get("error") {
                    panic!("{method}: {e}");
                }
                return reply["result"].clone();
            }
        }
    }

    /// Evaluates `expression` in the page and returns its value.
    fn eval(&mut self, session: &str, expression: &str) -> serde_json::Value {
        let r = self.call(
            Some(session),
            "Runtime.evaluate",
            serde_json::json!({ "expression": expression, "returnByValue": true }),
        );
        assert!(
            r.get("exceptionDetails").is_none(),
            "{expression}: {}",
            r["exceptionDetails"]
        );
        r["result"]["value"].clone()
    }
}

fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => u32::from(c - b'A'),
            b'a'..=b'z' => u32::from(c - b'a') + 26,
            b'0'..=b'9' => u32::from(c - b'0') + 52,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        }
    };
    let mut out = Vec::new();
    let bytes: Vec<u8> = text.bytes().filter(|&c| c != b'=').collect();
    for chunk in bytes.chunks(4) {
        let mut n = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            n |= value(c) << (18 - 6 * i);
        }
        out.extend_from_slice(&n.to_be_bytes()[1..chunk.len()]);
    }
    out
}

/// The pixels of a PNG whose colour is not a grey (the page draws its background, grid, axes and
/// labels in greys; only the traces are coloured), and the pixel count.
fn coloured_pixels(png_bytes: &[u8]) -> (usize, usize) {
    let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    assert!(channels >= 3, "{:?}", info.color_type);
    let pixels = &buf[..info.buffer_size()];
    let coloured = pixels
        .chunks(channels)
        .filter(|p| {
            let (lo, hi) = (p[..3].iter().min().unwrap(), p[..3].iter().max().unwrap());
            hi - lo > 80
        })
        .count();
    (coloured, (info.width * info.height) as usize)
}

fn robot_file() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml").to_string()
}

/// Lines a child writes on a pipe, collected by a thread.
fn collect(mut pipe: impl Read + Send + 'static) -> Arc<Mutex<String>> {
    let text = Arc::new(Mutex::new(String::new()));
    let into = text.clone();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = pipe.read(&mut buf) {
            if n == 0 {
                return;
            }
            into.lock()
                .unwrap()
                .push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    });
    text
}

fn wait_for(what: &str, limit_s: u64, mut ready: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(limit_s);
    while !ready() {
        assert!(Instant::now() < deadline, "waited {limit_s} s for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
#[ignore = "needs chromium (apt-get install -y --no-install-recommends chromium) and nbc"]
fn the_live_page_plots_the_served_robot_and_its_stop_button_brakes_the_run() {
    let dir = tempfile::tempdir().unwrap();
    nxtbal(dir.path())
        .args(["tune", "--config", &robot_file(), "--method", "lqr", "-q"])
        .args(["--out", "tuned"])
        .assert()
        .success();
    let result = "tuned/result.toml";
    // The served brick, its log kept: it says when it had to brake motors a client left running.
    let mut server = Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
        .current_dir(dir.path())
        .args(["brick", "serve", "--sim", "--listen", "127.0.0.1:0"])
        .args(["--result", result, "--set", "virtual.world=\"robot\""])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let server_log = collect(server.stderr.take().unwrap());
    let mut first = String::new();
    BufReader::new(server.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    let _server = KillOnDrop(server);
    let addr = first
        .split_whitespace()
        .find(|w| w.starts_with("127.0.0.1:"))
        .unwrap_or_else(|| panic!("no address in {first:?}"))
        .to_string();
    let tcp = format!("tcp:{addr}");
    let deployed = run_json(
        dir.path(),
        &["deploy", "--result", result, "--brick", &tcp, "--json"],
    );
    assert_eq!(deployed["verified"], true, "{deployed}");

    let mut run = Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
        .current_dir(dir.path())
        .args(["run", "--brick", &tcp, "--result", result])
        .args(["--live", "127.0.0.1:0", "--duration", "8", "--out", "run"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let run_out = collect(run.stdout.take().unwrap());
    let run_err = collect(run.stderr.take().unwrap());
    let mut run = KillOnDrop(run);
    let mut url = String::new();
    wait_for("the page's URL", 60, || {
        let text = run_err.lock().unwrap();
        if let Some(at) = text.find("live scope: http://127.0.0.1:") {
            url = text[at + "live scope: ".len()..]
                .split_whitespace()
                .next()
                .unwrap()
                .to_string();
            true
        } else {
            false
        }
    });

    let mut browser = Browser::launch();
    let target = browser.call(
        None,
        "Target.createTarget",
        serde_json::json!({ "url": url }),
    )["targetId"]
        .clone();
    let session = browser.call(
        None,
        "Target.attachToTarget",
        serde_json::json!({ "targetId": target, "flatten": true }),
    )["sessionId"]
        .as_str()
        .unwrap()
        .to_string();
    // A tab in the background gets no animation frames (the page draws on them).
    browser.call(Some(&session), "Page.bringToFront", serde_json::json!({}));

    // Three seconds of the run's telemetry (its own clock, from the records).
    wait_for("3 s of telemetry in the page", 60, || {
        browser
            .eval(&session, "window.nxtbal ? window.nxtbal.last_t : 0")
            .as_f64()
            .unwrap_or(0.0)
            >= 3.0
    });
    let count_expr =
        "Object.fromEntries(Object.entries(window.nxtbal.traces).map(([k, v]) => [k, v.length]))";
    // Telemetry every 20 ms is 150 records in 3 s; on a loaded machine the link gives fewer (seen
    // 88 at 3 s with a load of 6 on 2 cores), so the page is given until 6 s of the 8 s run.
    let mut counts = serde_json::Value::Null;
    wait_for("100 points per trace", 60, || {
        counts = browser.eval(&session, count_expr);
        let t = browser
            .eval(&session, "window.nxtbal.last_t")
            .as_f64()
            .unwrap_or(0.0);
        let least = counts
            .as_object()
            .and_then(|c| c.values().filter_map(|n| n.as_u64()).min())
            .unwrap_or(0);
        least >= 100 || t >= 6.0
    });
    let counts = counts.as_object().unwrap();
    // The served brick's program drives ports B and C (the robot file's deploy ports).
    let names: Vec<&str> = counts.keys().map(String::as_str).collect();
    assert_eq!(names.len(), 5, "gyro, two powers, two wheels: {counts:?}");
    for name in ["gyro", "power B", "power C", "rotation B", "rotation C"] {
        let n = counts[name].as_u64().unwrap_or(0);
        // 3 s of telemetry every 20 ms is 150 records.
        assert!(n >= 100, "{name}: {n} points ({counts:?})");
    }
    let phase = browser.eval(&session, "window.nxtbal.phase");
    assert!(
        phase == "calibrating" || phase == "balancing",
        "the program's phase: {phase}"
    );

    // The plot area (inside the panels' frames) of a screenshot is not blank.
    let area = browser.eval(
        &session,
        "(() => { const r = document.getElementById('plot').getBoundingClientRect(); \
         const p = window.nxtbal.plot; \
         return { x: r.left + p.x0, y: r.top + p.y0, width: p.x1 - p.x0, height: p.y1 - p.y0, scale: 1 }; })()",
    );
    assert!(area["width"].as_f64().unwrap() > 500.0, "{area}");
    let shot = browser.call(
        Some(&session),
        "Page.captureScreenshot",
        serde_json::json!({ "format": "png", "clip": area }),
    );
    let png_bytes = base64_decode(shot["data"].as_str().unwrap());
    let (coloured, total) = coloured_pixels(&png_bytes);
    // Five traces 1.5 px wide over 3 s of a 10 s window: some thousands of pixels.
    assert!(
        coloured > 1000,
        "only {coloured} of {total} pixels of the plot area are a trace's colour"
    );
    // To look at it: NXTBAL_LIVE_SCREENSHOT=plot.png.
    if let Some(path) = std::env::var_os("NXTBAL_LIVE_SCREENSHOT") {
        std::fs::write(path, &png_bytes).unwrap();
    }

    // Press Stop, as a user would: a click at the button's centre.
    let centre = browser.eval(
        &session,
        "(() => { const r = document.getElementById('stop').getBoundingClientRect(); \
         return [r.left + r.width / 2, r.top + r.height / 2]; })()",
    );
    for kind in ["mousePressed", "mouseReleased"] {
        browser.call(
            Some(&session),
            "Input.dispatchMouseEvent",
            serde_json::json!({ "type": kind, "x": centre[0], "y": centre[1],
                                "button": "left", "clickCount": 1 }),
        );
    }
    let mut status = None;
    wait_for("the run to end after Stop", 60, || {
        status = run.0.try_wait().unwrap();
        status.is_some()
    });
    let status = status.unwrap();
    let err = run_err.lock().unwrap().clone();
    let out = run_out.lock().unwrap().clone();
    assert_eq!(
        status.code(),
        Some(130),
        "Ctrl-C's exit status\n{out}\n{err}"
    );
    assert!(
        err.contains("the live page's Stop button") && err.contains("The motors were stopped"),
        "{err}"
    );
    // It ended before its 8 s: the last record is well short of them.
    let csv = std::fs::read_to_string(dir.path().join("run/run.csv")).unwrap();
    let last_t: f64 = csv
        .lines()
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        last_t > 3.0 && last_t < 7.0,
        "the last record at {last_t} s"
    );
    // The page was told.
    wait_for("the page to show the end", 10, || {
        browser.eval(&session, "window.nxtbal.ended") == true
    });
    let end = browser.eval(&session, "window.nxtbal.end.lines.join('\\n')");
    assert!(
        end.as_str().unwrap().contains("Stop button"),
        "the page's end: {end}"
    );

    // The served brick: no program running, every motor unpowered and idle; and it was the run
    // that stopped them (the server brakes a client's motors itself only when the client left
    // without doing so, and logs it).
    let tcp_addr: nxtbal::nxt::tcp::TcpAddr = addr.parse().unwrap();
    let transport =
        nxtbal::nxt::tcp::TcpTransport::connect(&tcp_addr, Duration::from_secs(5)).unwrap();
    let mut brick = nxtbal::nxt::brick::Brick::new(Box::new(transport));
    assert_eq!(brick.current_program_name().unwrap(), None);
    for port in 0..3 {
        let s = brick.get_output_state(port).unwrap();
        assert_eq!(s.power_pct, 0, "port {port}: {s:?}");
        assert_eq!(
            s.run_state,
            nxtbal::nxt::protocol::RunState::Idle,
            "port {port}: {s:?}"
        );
    }
    drop(brick);
    let log = server_log.lock().unwrap().clone();
    assert!(
        !log.contains("left without ending its session"),
        "the server had to brake the run's motors: {log}"
    );
}

/// `GET path` on `addr`, read to its end (the server closes an event stream when the run ends).
fn http_get(addr: &str, path: &str) -> String {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    text
}

#[test]
fn run_sim_live_replays_every_loop_to_the_page_and_ends_with_the_verdict() {
    let dir = tempfile::tempdir().unwrap();
    // --open starts $BROWSER on the page: here a script that notes the URL it was given.
    let browser = dir.path().join("browser.sh");
    std::fs::write(
        &browser,
        "#!/bin/sh\necho \"$1\" > opened.tmp && mv opened.tmp opened\n",
    )
    .unwrap();
    std::fs::set_permissions(
        &browser,
        std::os::unix::fs::PermissionsExt::from_mode(0o755),
    )
    .unwrap();
    let mut run = Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
        .current_dir(dir.path())
        .env("BROWSER", &browser)
        .args(["run", "--sim", "--config", &robot_file(), "--duration", "2"])
        .args([
            "--live", "--open", "--speed", "20", "--out", "run", "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = collect(run.stdout.take().unwrap());
    let err = collect(run.stderr.take().unwrap());
    let mut run = KillOnDrop(run);
    let opened = dir.path().join("opened");
    wait_for("the browser to be started", 60, || opened.is_file());
    let url = std::fs::read_to_string(&opened).unwrap();
    assert!(
        err.lock()
            .unwrap()
            .contains(&format!("live scope: {}", url.trim())),
        "the URL printed is the one opened: {url}"
    );
    let addr = url
        .trim()
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .to_string();
    let page = http_get(&addr, "/");
    assert!(
        page.starts_with("HTTP/1.1 200") && page.contains("<canvas"),
        "{page}"
    );
    // The replay waits for its first viewer, so this one sees every loop.
    let events = http_get(&addr, "/events");
    let status = run.0.wait().unwrap();
    assert!(status.success(), "{}", err.lock().unwrap());
    let json: serde_json::Value = serde_json::from_str(&out.lock().unwrap()).unwrap();
    let rows = std::fs::read_to_string(dir.path().join("run/run.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    // 2 s of the robot file's 4 ms loop.
    assert_eq!(rows, 500);
    assert_eq!(events.matches("event: sample\n").count(), rows);
    assert!(events.contains("\"traces\":[\"true pitch\",\"estimated pitch\"]"));
    let end = events
        .split("event: end\ndata: ")
        .nth(1)
        .expect("an end event");
    let end: serde_json::Value = serde_json::from_str(end.trim()).unwrap();
    assert_eq!(end["outcome"], "stayed up", "{end}");
    assert!(
        end["lines"][0]
            .as_str()
            .unwrap()
            .contains(json["verdict"].as_str().unwrap()),
        "{end}"
    );
}

#[test]
fn live_takes_only_loopback_addresses_and_speed_needs_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = nxtbal(dir.path())
        .args([
            "run",
            "--sim",
            "--config",
            &robot_file(),
            "--live",
            "0.0.0.0:8080",
        ])
        .assert()
        .code(2)
        .get_output()
        .clone();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("0.0.0.0:8080") && err.contains("loopback"),
        "{err}"
    );
    let out = nxtbal(dir.path())
        .args(["run", "--sim", "--config", &robot_file(), "--speed", "2"])
        .assert()
        .code(2)
        .get_output()
        .clone();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--live"), "{err}");
    // A busy port is named, with the way out.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let out = nxtbal(dir.path())
        .args(["run", "--sim", "--config", &robot_file(), "--duration", "1"])
        .args(["--live", &format!("127.0.0.1:{port}")])
        .assert()
        .failure()
        .get_output()
        .clone();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("127.0.0.1:{port}")) && err.contains("127.0.0.1:0"),
        "{err}"
    );
    assert!(
        !dir.path().join("nxtbal-out").exists(),
        "no output folder for a run that never started"
    );
}
