//! The rough edges a newcomer hit on a fresh machine (issue 19, part 3), each checked from the
//! command line.

mod common;

use common::nxtbal_in as nxtbal;

#[test]
fn brick_serve_on_a_busy_port_says_how_to_take_a_free_one() {
    let dir = tempfile::tempdir().unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let out = nxtbal(dir.path())
        .args(["brick", "serve", "--sim", "--listen", &addr])
        .assert()
        .failure()
        .get_output()
        .clone();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&addr) && err.contains("in use") && err.contains("--listen 127.0.0.1:0"),
        "{err}"
    );
}

#[test]
fn brick_serve_on_port_0_prints_the_port_it_took() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, addr) = common::serve_virtual_brick_in(dir.path(), &[]);
    let port: u16 = addr.rsplit(':').next().unwrap().parse().unwrap();
    assert_ne!(port, 0);
    // It is the one it listens on: a client's handshake is answered there.
    let mut s = std::net::TcpStream::connect(&addr).unwrap();
    std::io::Write::write_all(&mut s, &[0x98]).unwrap();
    let mut kind = [0u8; 3];
    std::io::Read::read_exact(&mut s, &mut kind).unwrap();
    assert_eq!(&kind, b"usb");
}

#[test]
fn without_gains_the_hint_names_the_templates_arity() {
    let dir = tempfile::tempdir().unwrap();
    // The seed template (the embedded seed config): K1,K2, two gains.
    let out = nxtbal(dir.path())
        .args(["deploy", "--dry-run"])
        .assert()
        .failure()
        .get_output()
        .clone();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--gains K1,K2 (the seed template takes 2 gains)"),
        "{err}"
    );
    let out = nxtbal(dir.path())
        .args(["run", "--sim"])
        .assert()
        .code(2)
        .get_output()
        .clone();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--gains K1,K2 (the seed template takes 2 gains)"),
        "{err}"
    );
    // The seed's program on a robot file still names the seed's two.
    let robot = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");
    let out = nxtbal(dir.path())
        .args(["run", "--sim", "--config", robot, "--template", "seed"])
        .assert()
        .failure()
        .get_output()
        .clone();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("takes 2 gains"), "{err}");
}

#[test]
fn the_completions_help_says_to_make_the_folder_and_install_bash_completion() {
    let dir = tempfile::tempdir().unwrap();
    let out = nxtbal(dir.path())
        .args(["help", "completions"])
        .assert()
        .success()
        .get_output()
        .clone();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("mkdir -p ~/.local/share/bash-completion/completions")
            && text.contains("bash-completion package"),
        "{text}"
    );
}

#[test]
fn a_tcp_brick_is_described_in_words() {
    let dir = tempfile::tempdir().unwrap();
    let (_server, addr) = common::serve_virtual_brick_in(dir.path(), &[]);
    let out = nxtbal(dir.path())
        .args(["brick", "info", "--brick", &format!("tcp:{addr}")])
        .assert()
        .success()
        .get_output()
        .clone();
    let text = String::from_utf8_lossy(&out.stdout);
    // The virtual brick's server reports a USB link, as nxt-server does for a brick on USB.
    assert!(
        text.contains(&format!(
            "tcp:{addr} (an nxt-server; it says its brick is on USB)"
        )),
        "{text}"
    );
    assert!(!text.contains("(usb)"), "{text}");
}

/// gyro-idle on a port with nothing plugged in (the virtual brick's gyro is on S4): the error
/// says what to do and nothing about motors, which gyro-idle never moves, nor about records
/// kept when none were.
#[test]
fn gyro_idle_on_an_empty_port_says_nothing_of_motors() {
    let dir = tempfile::tempdir().unwrap();
    nxtbal(dir.path())
        .args(["init", "--model", "nxtway"])
        .assert()
        .success();
    let out = nxtbal(dir.path())
        .args(["gyro-idle", "--brick", "sim", "--port", "S1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("nothing seems plugged into S1") && err.contains("--port"),
        "{err}"
    );
    assert!(!err.contains("motors"), "{err}");
    assert!(err.contains("nothing was recorded"), "{err}");
}

/// `--brick tcp:` at a port nothing listens on, and at one where a plain TCP echo answers: the
/// error says what was tried, what (if anything) answered, and how to start a brick server.
#[test]
fn a_tcp_brick_where_no_nxt_server_answers_says_how_to_start_one() {
    let dir = tempfile::tempdir().unwrap();
    let said = |addr: &str| {
        let out = nxtbal(dir.path())
            .args(["brick", "info", "--brick", &format!("tcp:{addr}")])
            .assert()
            .failure()
            .get_output()
            .clone();
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        for part in [
            addr,
            "nxtbal brick serve --sim",
            "nxt-server",
            "check the port",
        ] {
            assert!(err.contains(part), "{part}: {err}");
        }
        err
    };
    // A port taken and let go again: nothing listens there.
    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = free.local_addr().unwrap().to_string();
    drop(free);
    let err = said(&addr);
    assert!(err.contains("nothing listens there"), "{err}");
    // An echo: it answers the handshake byte 0x98 with itself.
    let echo = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = echo.local_addr().unwrap().to_string();
    std::thread::spawn(move || {
        for mut s in echo.incoming().flatten() {
            let mut r = s.try_clone().unwrap();
            std::thread::spawn(move || std::io::copy(&mut r, &mut s));
        }
    });
    let err = said(&addr);
    assert!(err.contains("does not speak the NXT protocol"), "{err}");
    assert!(err.contains("handshake 0x98 with 0x98"), "{err}");
}
