//! Helpers shared by the CLI tests.

#![allow(dead_code)]

use std::io::BufRead;

/// A child process killed when dropped (also when a test fails).
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `nxtbal` to run in `dir`.
pub fn nxtbal_in(dir: &std::path::Path) -> assert_cmd::Command {
    let mut c = assert_cmd::Command::cargo_bin("nxtbal").unwrap();
    c.current_dir(dir);
    c
}

/// `nxtbal ARGS` in `dir`, which must succeed: its stdout as JSON (a failure to parse shows
/// stdout and stderr).
pub fn run_json(dir: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let out = nxtbal_in(dir)
        .args(args)
        .assert()
        .success()
        .get_output()
        .clone();
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

/// Starts `nxtbal brick serve --sim` on a free loopback port; returns it and its `HOST:PORT`.
pub fn serve_virtual_brick() -> (KillOnDrop, String) {
    serve_virtual_brick_with(&[])
}

/// As [`serve_virtual_brick`], with more arguments (e.g. `--set KEY=VALUE`).
pub fn serve_virtual_brick_with(extra: &[&str]) -> (KillOnDrop, String) {
    serve_virtual_brick_in(std::path::Path::new("."), extra)
}

/// As [`serve_virtual_brick_with`], served from `dir` (where it finds `./nxtbal.toml`).
pub fn serve_virtual_brick_in(dir: &std::path::Path, extra: &[&str]) -> (KillOnDrop, String) {
    let served = serve_virtual_brick_piped(dir, extra, false, false);
    (served.server, served.addr)
}

/// A served virtual brick with the pipes asked for.
pub struct Served {
    /// The server.
    pub server: KillOnDrop,
    /// Its `HOST:PORT`.
    pub addr: String,
    /// Its stdin, when piped.
    pub stdin: Option<std::process::ChildStdin>,
    /// Its stderr (the log), when piped.
    pub stderr: Option<std::process::ChildStderr>,
}

/// `nxtbal brick serve --sim` from `dir` on a free loopback port, `extra` arguments after the
/// listen address, stdin and stderr piped when asked (else closed and dropped).
pub fn serve_virtual_brick_piped(
    dir: &std::path::Path,
    extra: &[&str],
    stdin: bool,
    stderr: bool,
) -> Served {
    use std::process::Stdio;
    let pipe = |yes: bool| if yes { Stdio::piped() } else { Stdio::null() };
    let mut server = std::process::Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
        .current_dir(dir)
        .args(["brick", "serve", "--sim", "--listen", "127.0.0.1:0"])
        .args(extra)
        .stdin(pipe(stdin))
        .stdout(Stdio::piped())
        .stderr(pipe(stderr))
        .spawn()
        .expect("nxtbal starts");
    let stdout = server.stdout.take().expect("piped stdout");
    let (stdin, stderr) = (server.stdin.take(), server.stderr.take());
    let server = KillOnDrop(server);
    let mut line = String::new();
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .expect("the server says where it listens");
    let addr = line
        .split_whitespace()
        .find(|w| w.starts_with("127.0.0.1:"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_string();
    Served {
        server,
        addr,
        stdin,
        stderr,
    }
}

/// The typed robot of a robot file.
pub fn load_robot(
    path: &std::path::Path,
) -> Result<nxtbal::control::robust::RobotConfig, nxtbal::config::ConfigError> {
    nxtbal::control::robust::RobotConfig::from_config(&nxtbal::config::Config::load(path, &[])?)
}

/// The typed robot of the shipped `data/nxtway-gs.toml` (the published NXTway-GS parameters).
pub fn shipped_robot() -> nxtbal::control::robust::RobotConfig {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/nxtway-gs.toml");
    load_robot(&path).expect("data/nxtway-gs.toml loads")
}

/// The typed robot of robot-file text.
pub fn parse_robot(
    text: &str,
    origin: &str,
) -> Result<nxtbal::control::robust::RobotConfig, nxtbal::config::ConfigError> {
    nxtbal::control::robust::RobotConfig::from_config(&nxtbal::config::Config::from_toml_str(
        text,
        origin,
        &[],
    )?)
}

/// The nbc on PATH. Tests that call this are `#[ignore = "needs nbc (apt-get install nbc)"]`, so
/// it is there when they run; if not, they fail saying so.
pub fn nbc() -> nxtbal::nxc::nbc::Nbc {
    nxtbal::nxc::nbc::Nbc::locate("").unwrap_or_else(|e| panic!("{e}"))
}
