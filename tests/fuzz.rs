//! Seeded random-input tests: every decoder on both sides of the link gets at least 10^5 inputs
//! (telegrams for the firmware and the request decoder, replies for every reply decoder, the TCP
//! reply splitter, the serial framing, the config loader with `--set`, the RXE check) and must
//! answer each with a value or an error, never a panic or a wrong-length result. The server's
//! own splitter is fuzzed in `virtual_brick::server`'s unit tests. The cargo-fuzz targets in
//! `fuzz/` cover the same surfaces without a bound.

use nxtbal::config::Config;
use nxtbal::nxt::protocol::{
    self, check_reply, Command, DeviceInfo, FindResult, FirmwareVersion, InputValues,
    MessageReadReply, OpenReply, OutputState, ReadReply, WriteReply,
};
use nxtbal::nxt::serial::{Framed, SetTimeout};
use nxtbal::virtual_brick::Firmware;
use rand_xoshiro::rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::io::{self, Read, Write};
use std::time::Duration;

const N: usize = 100_000;

/// Opcodes worth hitting often: every one the protocol module knows, and a few it does not.
const OPCODES: &[u8] = &[
    0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0B, 0x0C, 0x0D, 0x0E, 0x0F,
    0x10, 0x11, 0x13, 0x80, 0x81, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8A, 0x8B, 0x8C,
    0x8D, 0x90, 0x91, 0x92, 0x94, 0x98, 0x99, 0x9A, 0x9B, 0xA0, 0xA1, 0xA2, 0xA4, 0x12, 0x55, 0xFF,
];

struct Gen(Xoshiro256PlusPlus);

impl Gen {
    fn new(seed: u64) -> Gen {
        Gen(Xoshiro256PlusPlus::seed_from_u64(seed))
    }
    fn below(&mut self, n: usize) -> usize {
        (self.0.next_u64() % n as u64) as usize
    }
    fn byte(&mut self) -> u8 {
        self.0.next_u64() as u8
    }
    fn pick<T: Copy>(&mut self, from: &[T]) -> T {
        from[self.below(from.len())]
    }
    /// Mostly telegram-shaped bytes: a plausible first byte and opcode, a length around the
    /// layouts' (0..=70), bytes that are often 0, small or 0xFF.
    fn telegram(&mut self, first: &[u8]) -> Vec<u8> {
        // Half the time one of the layouts' lengths, so that many telegrams decode.
        const LENS: &[usize] = &[
            2, 3, 4, 5, 6, 7, 8, 10, 12, 16, 20, 22, 23, 25, 26, 28, 33, 64,
        ];
        let len = if self.below(2) == 0 {
            self.pick(LENS)
        } else {
            self.below(71)
        };
        let mut t: Vec<u8> = (0..len)
            .map(|_| match self.below(4) {
                0 => 0,
                1 => self.below(20) as u8,
                2 => 0xFF,
                _ => self.byte(),
            })
            .collect();
        if let Some(b) = t.first_mut() {
            *b = if self.below(8) == 0 {
                self.byte()
            } else {
                self.pick(first)
            };
        }
        if t.len() > 1 && self.below(8) != 0 {
            t[1] = self.pick(OPCODES);
        }
        t
    }
}

#[test]
fn requests_never_panic_either_decoder() {
    let mut g = Gen::new(1);
    let mut fw = Firmware::new(&Config::seed().virtual_brick);
    let mut decoded = 0;
    for _ in 0..N {
        let t = g.telegram(&[0x00, 0x01, 0x80, 0x81]);
        if let Ok((cmd, reply_wanted)) = Command::decode_request(&t) {
            decoded += 1;
            // What decodes encodes back to a request the decoder reads the same.
            let again = cmd
                .encode(reply_wanted)
                .expect("a decoded request re-encodes");
            assert_eq!(Command::decode_request(&again).unwrap().0, cmd, "{t:02X?}");
        }
        if let Some(reply) = fw.handle(&t) {
            assert_eq!(reply[0], 0x02);
            assert_eq!(reply[1], t[1]);
            // Opcodes are shared between direct (< 0x80) and system (>= 0x80) commands only
            // by number: the length table is for the command class an opcode belongs to.
            let in_class = (t[0] & 0x7F == 0x01) == (t[1] >= 0x80);
            match protocol::expected_reply_len(t[1]) {
                Some(n) if in_class => assert_eq!(reply.len(), n, "reply to {t:02X?}"),
                _ => {}
            }
        }
        // Keep the brick's handle table from filling for good.
        if g.below(64) == 0 {
            for h in 0..16 {
                let _ = fw.handle(&[0x01, 0x84, h]);
            }
        }
    }
    // Most random telegrams break some argument rule; about one in a hundred decodes.
    assert!(decoded > N / 200, "only {decoded} requests decoded");
}

#[test]
fn replies_never_panic_any_decoder() {
    let mut g = Gen::new(2);
    for _ in 0..N {
        let r = g.telegram(&[0x02]);
        let op = g.pick(OPCODES);
        let _ = check_reply(op, &r);
        let _ = protocol::decode_empty_reply(op, &r);
        let _ = protocol::decode_handle(op, &r);
        let _ = OpenReply::decode_reply(op, &r);
        let _ = FindResult::decode_reply(op, &r);
        let _ = OutputState::decode_reply(&r);
        let _ = InputValues::decode_reply(&r);
        let _ = FirmwareVersion::decode_reply(&r);
        let _ = DeviceInfo::decode_reply(&r);
        let _ = protocol::decode_bt_address(&r);
        let _ = protocol::decode_battery_mv(&r);
        let _ = protocol::decode_keep_alive_ms(&r);
        let _ = protocol::decode_ls_status(&r);
        let _ = protocol::decode_ls_read(&r);
        let _ = protocol::decode_program_name(&r);
        let _ = protocol::decode_delete(&r);
        let _ = MessageReadReply::decode_reply(&r);
        if let Ok(read) = ReadReply::decode_reply(&r) {
            assert!(read.data.len() <= usize::from(read.requested_count));
            assert!(read.data.len() + 6 <= r.len());
        }
        let _ = WriteReply::decode_reply(&r);
    }
}

#[test]
fn the_tcp_reply_splitter_never_panics() {
    let mut g = Gen::new(3);
    for _ in 0..N {
        let r = g.telegram(&[0x02]);
        if let Some(n) = nxtbal::nxt::tcp::reply_len(&r)
            && r.len() >= 2
        {
            assert!(n >= 3, "{r:02X?} gave {n}");
        }
    }
}

/// A serial line that reads out a fixed byte string in small pieces, then ends.
struct Line {
    bytes: Vec<u8>,
    at: usize,
    chunk: usize,
}

impl Read for Line {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.at >= self.bytes.len() {
            return Ok(0);
        }
        let n = buf.len().min(self.chunk).min(self.bytes.len() - self.at);
        buf[..n].copy_from_slice(&self.bytes[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
}

impl Write for Line {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl SetTimeout for Line {
    fn set_timeout(&mut self, _: Duration) -> io::Result<()> {
        Ok(())
    }
}

#[test]
fn serial_framing_never_panics() {
    let mut g = Gen::new(4);
    for _ in 0..N {
        let mut bytes = Vec::new();
        if g.below(2) == 0 {
            // A plausible length prefix, then a reply-like body.
            let body = g.telegram(&[0x02]);
            let len = if g.below(4) == 0 {
                g.below(70_000)
            } else {
                body.len()
            };
            bytes.extend((len as u16).to_le_bytes());
            bytes.extend(body);
        } else {
            bytes = (0..g.below(12)).map(|_| g.byte()).collect();
        }
        let chunk = 1 + g.below(8);
        let mut framed = Framed::new(
            Line {
                bytes,
                at: 0,
                chunk,
            },
            "fuzz",
        );
        for _ in 0..3 {
            match framed.recv(Duration::from_millis(1)) {
                Ok(r) => assert!(!r.is_empty() && r.len() <= nxtbal::nxt::serial::MAX_REPLY_LEN),
                Err(_) => break,
            }
        }
    }
}

/// Keys of the seed config (dotted), for overrides that reach the validation.
fn config_keys() -> Vec<String> {
    fn walk(prefix: &str, table: &toml::Table, out: &mut Vec<String>) {
        for (k, v) in table {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(t) => walk(&key, t, out),
                _ => out.push(key),
            }
        }
    }
    let table: toml::Table = Config::seed().to_toml_string().parse().unwrap();
    let mut keys = Vec::new();
    walk("", &table, &mut keys);
    keys
}

#[test]
fn the_config_loader_with_set_never_panics() {
    let mut g = Gen::new(5);
    let keys = config_keys();
    assert!(keys.len() > 30);
    let values = [
        "0",
        "-1",
        "1",
        "1e308",
        "-1e308",
        "nan",
        "inf",
        "-inf",
        "1e12",
        "4294967296",
        "18446744073709551615",
        "0.000001",
        "\"\"",
        "\"x\"",
        "[]",
        "[1, 2]",
        "true",
        "{}",
        "1000000000",
        "9e15",
        "\"\\u0000\"",
        "[[1]]",
        "{a = 1}",
        "=",
        "\"",
        "'",
        "[",
        "1_0",
    ];
    let mut ok = 0;
    for i in 0..N {
        let key: String = match g.below(8) {
            0 => (0..g.below(12))
                .map(|_| g.pick(b"ab.z_=[]\" ") as char)
                .collect(),
            _ => keys[g.below(keys.len())].clone(),
        };
        let value: String = match g.below(4) {
            0 => (g.0.next_u64() as i64).to_string(),
            1 => f64::from_bits(g.0.next_u64()).to_string(),
            _ => g.pick(&values).to_string(),
        };
        let over = [format!("{key}={value}")];
        // A small base text keeps each parse fast; every hundredth the whole seed config.
        let text = if i % 100 == 0 {
            include_str!("../data/simplebalance.toml")
        } else {
            ""
        };
        match Config::from_toml_str(text, "fuzz", &over) {
            Ok(c) => {
                ok += 1;
                c.validate().expect("a loaded config is valid");
            }
            Err(e) => assert!(!e.to_string().is_empty()),
        }
    }
    assert!(ok > 100, "only {ok} configs loaded");
}

#[test]
fn the_rxe_loader_never_panics() {
    // Mutations of a real program (nbc's output for the servo template) reach past the header.
    let real = include_bytes!("vm/fixtures/servo.rxe");
    assert!(nxtbal::vm::rxe::Program::load(real).is_ok());
    let mut g = Gen::new(7);
    for _ in 0..N {
        let mut bytes = real.to_vec();
        for _ in 0..1 + g.below(4) {
            let at = g.below(bytes.len());
            bytes[at] = match g.below(3) {
                0 => g.byte(),
                1 => 0xFF,
                _ => 0,
            };
        }
        if g.below(8) == 0 {
            bytes.truncate(g.below(bytes.len()));
        }
        let _ = nxtbal::vm::rxe::Program::load(&bytes);
    }
}

#[test]
fn the_rxe_check_never_panics() {
    let mut g = Gen::new(6);
    for _ in 0..N {
        let mut bytes: Vec<u8> = (0..g.below(64)).map(|_| g.byte()).collect();
        if g.below(2) == 0 {
            let header = b"MindstormsNXT\0\x00\x05";
            let n = header.len().min(bytes.len());
            bytes[..n].copy_from_slice(&header[..n]);
        }
        let _ = nxtbal::nxc::nbc::check_rxe(&bytes);
    }
}

// --- Issue 20 item 7: the loader with a bounded VM run, the server's splitter, the result file.

/// Most instructions one frame can run: the frame's VM budget over the cheapest class, plus the
/// instruction that overruns it (`vm::timing`: an overrun is finished and charged to the next
/// frames).
fn most_per_frame(costs: &nxtbal::vm::timing::CostTable) -> u64 {
    let cheapest = costs.costs_us.iter().copied().fold(f64::INFINITY, f64::min);
    (costs.frame_budget_us() / cheapest).ceil() as u64 + 1
}

#[test]
fn mutated_programs_load_or_fail_and_run_bounded() {
    use nxtbal::vm::{io::HeadlessIo, io::HeadlessSettings, rxe::Program, Status, Vm, VmSettings};
    use std::sync::Arc;
    // Real programs from nbc (tests/vm/fixtures), mutated a few bytes at a time so that most
    // still load and run into what the mutation broke.
    let seeds: [&[u8]; 4] = [
        include_bytes!("vm/fixtures/arith.rxe"),
        include_bytes!("vm/fixtures/tasks.rxe"),
        include_bytes!("vm/fixtures/strings.rxe"),
        include_bytes!("vm/fixtures/memory.rxe"),
    ];
    const MAX_INSTRUCTIONS: u64 = 2_000;
    const MAX_MS: u32 = 50;
    let settings = VmSettings::default();
    let bound = MAX_INSTRUCTIONS + most_per_frame(&settings.costs);
    let mut g = Gen::new(20);
    let (mut loaded, mut ran, mut faulted) = (0, 0u64, 0);
    for _ in 0..N {
        let mut bytes = seeds[g.below(seeds.len())].to_vec();
        for _ in 0..1 + g.below(3) {
            let at = g.below(bytes.len());
            bytes[at] = match g.below(4) {
                0 => g.byte(),
                1 => 0xFF,
                2 => bytes[at].wrapping_add(1),
                _ => 0,
            };
        }
        if g.below(16) == 0 {
            bytes.truncate(g.below(bytes.len()));
        }
        let Ok(program) = Program::load(&bytes) else {
            continue;
        };
        loaded += 1;
        let mut vm = Vm::new(
            Arc::new(program),
            HeadlessIo::new(HeadlessSettings::default()),
            settings.clone(),
        );
        let status = vm.run_bounded(MAX_MS, MAX_INSTRUCTIONS).clone();
        assert!(
            vm.instructions() <= bound,
            "{} instructions past the bound of {bound}",
            vm.instructions()
        );
        assert!(vm.elapsed_ms() <= MAX_MS, "{} ms", vm.elapsed_ms());
        if let Status::Faulted(f) = status {
            faulted += 1;
            assert!(!f.to_string().is_empty());
        }
        ran += vm.instructions();
    }
    eprintln!("{loaded} of {N} mutated programs loaded; {faulted} faulted; {ran} instructions");
    // The mutations mostly miss what the loader checks; some break what the VM checks.
    assert!(
        loaded > N / 4,
        "only {loaded} of {N} mutated programs loaded"
    );
    assert!(
        faulted > 0 && ran > N as u64,
        "{faulted} faults, {ran} instructions"
    );
}

#[test]
fn the_servers_splitter_resplits_concatenated_telegrams() {
    use nxtbal::virtual_brick::server::{next_telegram, Next, MAX_TELEGRAM};
    // Telegrams from the client's own encoder (random telegrams that decode, re-encoded), so
    // their lengths come from the protocol module, not the splitter. SET BRICK NAME and WRITE
    // have lengths the splitter cannot know (docs/design.md: it takes what arrived), so they
    // only come last.
    let mut g = Gen::new(21);
    let mut delimited: Vec<Vec<u8>> = Vec::new();
    let mut implicit: Vec<Vec<u8>> = Vec::new();
    while delimited.len() < 2_000 {
        let t = g.telegram(&[0x00, 0x01, 0x80, 0x81]);
        let Ok((cmd, reply)) = Command::decode_request(&t) else {
            continue;
        };
        let bytes = cmd.encode(reply).expect("a decoded request re-encodes");
        if bytes.len() > MAX_TELEGRAM {
            continue;
        }
        if bytes[0] & 0x7F == 0x01 && matches!(bytes[1], 0x83 | 0x98) {
            implicit.push(bytes);
        } else {
            delimited.push(bytes);
        }
    }
    assert!(!implicit.is_empty());
    let mut pairs = 0;
    for _ in 0..N {
        let count = 1 + g.below(6);
        let mut frames: Vec<&[u8]> = (0..count)
            .map(|_| delimited[g.below(delimited.len())].as_slice())
            .collect();
        if g.below(4) == 0 {
            frames.push(&implicit[g.below(implicit.len())]);
        }
        let stream = frames.concat();
        let mut at = 0;
        for (i, frame) in frames.iter().enumerate() {
            match next_telegram(&stream[at..]) {
                Next::Telegram(n) => {
                    assert_eq!(&stream[at..at + n], *frame, "frame {i} of {frames:02X?}")
                }
                other => panic!("frame {i} of {frames:02X?}: {other:?}"),
            }
            at += frame.len();
            pairs += 1;
        }
        assert_eq!(at, stream.len());
        // A frame cut short is incomplete, never a telegram that reaches past the cut.
        let last = frames[frames.len() - 1];
        let cut = stream.len() - 1 - g.below(last.len() - 1);
        match next_telegram(&stream[stream.len() - last.len()..cut]) {
            Next::Incomplete => {}
            Next::Telegram(n) => assert!(n <= cut - (stream.len() - last.len())),
            other => panic!("{other:?}"),
        }
    }
    eprintln!("{pairs} telegrams re-split from {N} streams");
    assert!(pairs > N);
}

#[test]
fn mutated_result_files_load_or_fail_and_what_loads_round_trips() {
    use nxtbal::config::result::{Gain, TuneResult};
    let config = Config::seed();
    let gains = vec![
        Gain {
            name: "K1".into(),
            value: -42.5,
            unit: "m/s^2 per rad".into(),
        },
        Gain {
            name: "K2".into(),
            value: -7.25,
            unit: "m/s^2 per rad/s".into(),
        },
    ];
    let real =
        TuneResult::on(&config, "pso", nxtbal::config::TemplateKind::Seed, gains).to_toml_string();
    let original = TuneResult::from_toml_str(&real, "fuzz").expect("the real result loads");
    // The result's own lines (the config it carries is fuzzed above); a quarter of the time
    // a line of the stored config.
    let lines: Vec<&str> = real.lines().collect();
    let config_at = lines
        .iter()
        .position(|l| l.starts_with("config"))
        .unwrap_or(lines.len());
    const TOKENS: &[&str] = &[
        "",
        "0",
        "-1",
        "1e309",
        "nan",
        "\"\"",
        "[]",
        "{}",
        "\"x\"",
        "true",
        "=",
        "[",
        "\"\"\"",
        "99999999999999999999",
        "schema = 1",
        "schema = 3",
        "[gains]",
        "'''",
    ];
    let mut g = Gen::new(22);
    let mut ok = 0;
    for _ in 0..N {
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        for _ in 0..1 + g.below(2) {
            let i = if g.below(4) == 0 || config_at == 0 {
                g.below(l.len())
            } else {
                g.below(config_at.min(l.len()))
            };
            match g.below(5) {
                0 => {
                    l.remove(i);
                }
                1 => l.insert(i, g.pick(TOKENS).to_string()),
                2 => {
                    // Replace the value after '='.
                    if let Some(eq) = l[i].find('=') {
                        let key = l[i][..eq].to_string();
                        l[i] = format!("{key}= {}", g.pick(TOKENS));
                    }
                }
                3 => {
                    let line = &mut l[i];
                    if !line.is_empty() {
                        let at = g.below(line.len());
                        if line.is_char_boundary(at) && line.is_char_boundary(at + 1) {
                            line.replace_range(at..at + 1, g.pick(&["0", "\"", "]", "x", "."]));
                        }
                    }
                }
                _ => {
                    let j = g.below(l.len());
                    l.swap(i, j);
                }
            }
            if l.is_empty() {
                break;
            }
        }
        let text = l.join("\n");
        match TuneResult::from_toml_str(&text, "fuzz") {
            Ok(r) => {
                ok += 1;
                // What loads is a result: its config loads, and it writes back to itself.
                assert!(r.config(&[]).is_ok(), "{text}");
                let written = r.to_toml_string();
                let again = TuneResult::from_toml_str(&written, "again")
                    .unwrap_or_else(|e| panic!("{e}\n{text}"));
                assert_eq!(again.to_toml_string(), written);
            }
            Err(e) => assert!(!e.to_string().is_empty()),
        }
    }
    eprintln!("{ok} of {N} mutated results loaded");
    // Many mutations are harmless (a comment, a reordered key), the rest are refused.
    assert!(ok > N / 50 && ok < N, "{ok} of {N} mutated results loaded");
    assert_eq!(original.gain_values(), vec![-42.5, -7.25]);
}
