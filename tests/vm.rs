//! The NXT bytecode VM against golden programs, corrupted files and random mutations.
//!
//! Golden programs (`tests/vm/*.nxc`) write their results to `out.txt`; the expected lines
//! (`tests/vm/*.expected`) come from C references run by gcc (`*_ref.c`) or, for the firmware's
//! own definitions and the scheduler, from hand-made tables; `tests/vm/make_expected.sh`
//! regenerates them and the compiled fixtures (`tests/vm/fixtures/*.rxe`, nbc 1.2.1.r4).

use nxtbal::vm::io::{HeadlessIo, HeadlessSettings};
use nxtbal::vm::opcodes::{self, Symbols};
use nxtbal::vm::rxe::{LoadError, Program};
use nxtbal::vm::{run_headless, Status, Vm, VmSettings};
use std::path::{Path, PathBuf};
use std::sync::Arc;

const GOLDEN: [&str; 3] = ["arith", "strings", "tasks"];

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/vm")
}

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(dir().join("fixtures").join(format!("{name}.rxe"))).unwrap()
}

fn expected(name: &str) -> Vec<String> {
    let text = std::fs::read_to_string(dir().join(format!("{name}.expected"))).unwrap();
    text.lines()
        .map(|l| {
            l.strip_prefix("C ")
                .or_else(|| l.strip_prefix("FW "))
                .unwrap_or(l)
                .to_string()
        })
        .collect()
}

/// Runs a program headless for up to 5 s and returns the lines of its out.txt.
fn run_golden(bytes: &[u8]) -> Vec<String> {
    run_golden_with(bytes, HeadlessSettings::default())
}

/// [`run_golden`] in a headless world of `settings`.
fn run_golden_with(bytes: &[u8], settings: HeadlessSettings) -> Vec<String> {
    let program = Arc::new(Program::load(bytes).expect("nbc output passes the loader's checks"));
    let run = run_headless(program, settings, VmSettings::default(), 5_000, 0);
    assert_eq!(run.status, Status::Finished, "the program ends normally");
    let out = run
        .io
        .files
        .get("out.txt")
        .expect("the program wrote out.txt");
    String::from_utf8(out.bytes.clone())
        .unwrap()
        .split("\r\n")
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect()
}

#[test]
fn golden_fixtures_give_the_expected_values() {
    for name in GOLDEN {
        let got = run_golden(&fixture(name));
        let want = expected(name);
        assert_eq!(got, want, "{name}: out.txt against {name}.expected");
    }
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn golden_programs_compiled_by_nbc_give_the_expected_values() {
    let tmp = tempfile::tempdir().unwrap();
    for name in GOLDEN {
        let out = tmp.path().join(format!("{name}.rxe"));
        let status = std::process::Command::new("nbc")
            .arg("-sm-")
            .arg(format!("-O={}", out.display()))
            .arg(dir().join(format!("{name}.nxc")))
            .status()
            .expect("nbc runs");
        assert!(status.success(), "nbc compiles {name}.nxc");
        let got = run_golden(&std::fs::read(&out).unwrap());
        assert_eq!(got, expected(name), "{name}");
    }
}

#[test]
fn every_clump_of_every_fixture_decodes_to_its_end() {
    for name in ["arith", "strings", "tasks", "servo", "display"] {
        let p = Program::load(&fixture(name)).unwrap();
        for (i, c) in p.clumps.iter().enumerate() {
            let mut pc = c.code_start;
            while pc < c.code_end {
                let (_, len) = opcodes::decode(&p.code[..c.code_end], pc)
                    .unwrap_or_else(|e| panic!("{name} clump {i}: {e}"));
                pc += len;
            }
            assert_eq!(
                pc, c.code_end,
                "{name} clump {i} ends on an instruction boundary"
            );
        }
    }
}

#[test]
fn disassembly_uses_the_symbol_file_names() {
    let p = Program::load(&fixture("tasks")).unwrap();
    let sym = Symbols::parse(&std::fs::read_to_string(dir().join("fixtures/tasks.sym")).unwrap());
    // nbc's symbol file names the clumps; the tasks of tasks.nxc are among them.
    for task in ["main", "a", "b", "c", "report"] {
        assert!(
            sym.clumps.iter().flatten().any(|n| n == task),
            "clump {task} in tasks.sym"
        );
    }
    let mut lines = Vec::new();
    for c in &p.clumps {
        let mut pc = c.code_start;
        while pc < c.code_end {
            let (instr, len) = opcodes::decode(&p.code[..c.code_end], pc).unwrap();
            lines.push(opcodes::format_instr(&instr, pc, &sym));
            pc += len;
        }
    }
    assert!(lines.iter().any(|l| l == "acquire m"), "{lines:#?}");
    assert!(lines.iter().any(|l| l == "release m"));
    assert!(lines.iter().any(|l| l.starts_with("wait2 ")));
}

/// The header fields of an .rxe (offset, name), each corrupted in turn.
#[test]
fn each_corrupted_header_field_is_refused_with_its_check() {
    let good = fixture("tasks");
    assert!(Program::load(&good).is_ok());
    let with = |off: usize, v: u16| {
        let mut b = good.clone();
        b[off..off + 2].copy_from_slice(&v.to_le_bytes());
        Program::load(&b)
    };
    let field = |off: usize| u16::from_le_bytes([good[off], good[off + 1]]);
    let mut bad_format = good.clone();
    bad_format[0] = b'm';
    assert_eq!(Program::load(&bad_format).unwrap_err(), LoadError::Format);
    assert!(matches!(
        with(14, 0x0002),
        Err(LoadError::Version { major: 2, .. })
    ));
    assert!(matches!(
        with(14, 0x0300),
        Err(LoadError::Version { minor: 3, .. })
    ));
    // DSCount, DSDefaultsSize: the segments no longer end where the code starts.
    assert!(matches!(
        with(0x10, field(0x10) + 1),
        Err(LoadError::Layout { .. })
    ));
    assert!(matches!(
        with(0x16, field(0x16) + 2),
        Err(LoadError::Layout { .. })
    ));
    // DSSize: zero, or beyond the pool.
    assert_eq!(with(0x12, 0).unwrap_err(), LoadError::EmptyDataspace);
    assert!(matches!(
        with(0x12, 40_000),
        Err(LoadError::PoolTooSmall { .. })
    ));
    // DSStaticSize larger than DSSize.
    assert!(matches!(
        with(0x14, field(0x12) + 1),
        Err(LoadError::OutOfBounds { .. })
    ));
    // DynDSDefaultsOffset, DynDSDefaultsSize: the stream no longer adds up.
    assert!(matches!(
        with(0x18, field(0x18) + 1),
        Err(LoadError::Defaults { .. })
    ));
    assert!(matches!(
        with(0x1A, field(0x1A) + 1),
        Err(LoadError::Defaults { .. })
    ));
    // MemMgrHead, MemMgrTail: the dope-vector list is broken.
    assert!(matches!(with(0x1C, 0x7FFF), Err(LoadError::MemMgr { .. })));
    assert!(matches!(
        with(0x1E, field(0x1E) + 1),
        Err(LoadError::MemMgr { .. })
    ));
    // DVArrayOffset: DV[0] no longer describes it.
    assert!(matches!(
        with(0x20, field(0x20) + 10),
        Err(LoadError::DopeVectorArray { .. } | LoadError::OutOfBounds { .. })
    ));
    // ClumpCount: zero, 255, or one more (the layout breaks).
    assert_eq!(with(0x22, 0).unwrap_err(), LoadError::ClumpCount(0));
    assert_eq!(with(0x22, 255).unwrap_err(), LoadError::ClumpCount(255));
    assert!(matches!(
        with(0x22, field(0x22) + 1),
        Err(LoadError::Layout { .. })
    ));
    // CodespaceCount: zero, or one more.
    assert_eq!(with(0x24, 0).unwrap_err(), LoadError::NoCode);
    assert!(matches!(
        with(0x24, field(0x24) + 1),
        Err(LoadError::Layout { .. })
    ));
    // Truncated files.
    assert!(matches!(
        Program::load(&good[..20]),
        Err(LoadError::TooShort { len: 20 })
    ));
    assert!(matches!(
        Program::load(&good[..good.len() - 2]),
        Err(LoadError::Layout { .. })
    ));
    // No clump can start: every fire count raised to 1. The clump records follow the TOC and
    // the default values, each segment starting on an even offset.
    let even = |x: usize| x + x % 2;
    let records = even(even(38 + 4 * field(0x10) as usize) + field(0x16) as usize);
    let mut b = good.clone();
    for i in 0..field(0x22) as usize {
        b[records + 4 * i] = b[records + 4 * i].max(1);
    }
    assert_eq!(Program::load(&b).unwrap_err(), LoadError::NothingRunnable);
}

/// A splitmix64 stream, seeded: the same mutations on every run.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

#[test]
fn random_mutations_never_panic_and_stay_within_their_budget() {
    let base = fixture("tasks");
    let mut rng = Rng(20_261_215);
    let settings = VmSettings::default();
    let per_frame = settings.costs.max_instructions_per_frame();
    let (mut loaded, mut ran) = (0, 0);
    for _ in 0..100_000 {
        let mut b = base.clone();
        let flips = 1 + rng.next() % 4;
        for _ in 0..flips {
            let at = (rng.next() % b.len() as u64) as usize;
            b[at] = rng.next() as u8;
        }
        let Ok(p) = Program::load(&b) else { continue };
        loaded += 1;
        let mut vm = Vm::new(
            Arc::new(p),
            HeadlessIo::new(HeadlessSettings::default()),
            settings.clone(),
        );
        let budget = 600;
        vm.run_bounded(40, budget);
        assert!(vm.instructions() <= budget + per_frame);
        ran += 1;
    }
    assert!(
        loaded > 1000,
        "enough mutants load to exercise the interpreter ({loaded})"
    );
    assert_eq!(loaded, ran);
    eprintln!("{loaded} of 100000 mutants loaded and ran");
}

#[test]
fn servo_template_runs_its_loop_and_answers_a_rate_with_power() {
    let program = Arc::new(Program::load(&fixture("servo")).unwrap());
    let mut world = HeadlessSettings::default();
    world.sensors[3].raw = 600; // the gyro on S4, at rest
    let mut vm = Vm::new(program, HeadlessIo::new(world), VmSettings::default());
    vm.run_ms(3_000);
    assert_eq!(*vm.status(), Status::Running);
    assert_eq!(vm.io.screen[0], "balancing", "calibration is over");
    assert_eq!(vm.io.applied_power(1), Some(0), "at rest, no power");
    // A pitch rate of +20 deg/s: the servo law's gains are all negative, so
    // u = -(K_PSI_DOT psi_dot + ...) is positive; the fixture's MOTOR_SIGN is -1 (the embedded
    // config's deploy.motor_sign), so both motors get a negative power.
    vm.io.set_sensor_raw(3, 620);
    vm.run_ms(100);
    for port in [1, 2] {
        let p = vm.io.applied_power(port).expect("motor on");
        assert!(p < 0, "port {port}: power {p}");
        // Battery compensation, by hand: after 0.1 s at 20 deg/s, psi = 0.0349 rad and the
        // filtered theta_dot is at least 0.89 of 0.349 rad/s, so u >= 34.19 * 0.0349 + 2.814 *
        // 0.349 + 0.835 * 0.0349 + 1.0995 * 0.31 = 2.5 V; on the 8000 mV battery the full scale
        // is 0.001089 * 8000 - 0.625 = 8.09 V, so |power| >= 31 %. The headless motors spin free
        // in the air, and their speed feeds back through theta_dot, so it is more, but far from
        // the rail. (nbc 1.2.1 compiled the template's first battery filter so that vb_mv fell
        // to 0.2 mV and every power was ±100: data/nxc/servo.nxc reads the battery on its own.)
        assert!((31..=90).contains(&-p), "port {port}: power {p}");
    }
}

#[test]
fn an_array_past_the_32k_pool_ends_the_program_with_err_mem() {
    // memory.nxc: 1 000 longs fit, 10 000 (40 000 bytes) cannot.
    let program = Arc::new(Program::load(&fixture("memory")).unwrap());
    let run = run_headless(
        program,
        HeadlessSettings::default(),
        VmSettings::default(),
        1_000,
        0,
    );
    match run.status {
        Status::Faulted(f) => assert_eq!(f.kind, nxtbal::vm::FaultKind::Memory, "{f}"),
        other => panic!("expected ERR_MEM, got {other:?}"),
    }
    assert_eq!(run.io.screen[0], "small ok");
    assert_eq!(run.io.screen[1], "", "the second TextOut is never reached");
}

fn nxtbal() -> assert_cmd::Command {
    assert_cmd::Command::cargo_bin("nxtbal").unwrap()
}

#[test]
fn vm_run_prints_the_screen_and_keeps_the_files() {
    let out = tempfile::tempdir().unwrap();
    let fixture = dir().join("fixtures/arith.rxe");
    let text = nxtbal()
        .args(["vm", "run"])
        .arg(&fixture)
        .args(["--duration", "1", "--json", "--out"])
        .arg(out.path())
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&text).unwrap();
    assert_eq!(v["status"], "finished");
    assert_eq!(v["files"][0]["name"], "out.txt");
    let written = std::fs::read_to_string(out.path().join("files/out.txt")).unwrap();
    assert_eq!(written.lines().next(), Some("-32768"));
    let csv = std::fs::read_to_string(out.path().join("io.csv")).unwrap();
    assert!(csv.starts_with("t_ms,a_power,"), "{csv}");
}

#[test]
fn vm_disasm_lists_every_clump_with_the_symbol_names() {
    let text = nxtbal()
        .args(["vm", "disasm"])
        .arg(dir().join("fixtures/tasks.rxe"))
        .arg("--symbols")
        .arg(dir().join("fixtures/tasks.sym"))
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let text = String::from_utf8(text).unwrap();
    for task in ["main", "a", "b", "c", "report"] {
        assert!(text.contains(&format!("thread {task} ")), "{text}");
    }
    assert!(text.contains("\tacquire m\n"), "{text}");
    assert!(!text.contains("; word"), "no undecodable word: {text}");
}

#[test]
fn vm_run_refuses_a_file_that_is_not_an_rxe_naming_the_check() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.rxe");
    std::fs::write(
        &bad,
        b"MindstormsNXT\0\x00\x03 and more bytes to pass the length check",
    )
    .unwrap();
    nxtbal()
        .args(["vm", "run"])
        .arg(&bad)
        .assert()
        .failure()
        .stderr(predicates::str::contains("file version 0.3"));
}

#[test]
fn headless_nothing_answers_on_the_i2c_bus() {
    // accel.nxc reads a HiTechnic accelerometer over the low-speed syscalls; the headless world
    // has none, so the transaction ends in a bus error, CommLSRead empties the buffer (as
    // cCmdWrapCommLSRead does), and NXC's ReadSensorHTAccel then indexes it anyway: INDEX out of
    // range is ERR_ARG in the firmware (c_cmd.c), so the program ends as on a brick with nothing
    // on the port. (On the virtual brick it reads 200, 0, 0: src/virtual_brick/tests.rs.)
    let program = Arc::new(Program::load(&fixture("accel")).unwrap());
    let run = run_headless(
        program,
        HeadlessSettings::default(),
        VmSettings::default(),
        2_000,
        0,
    );
    match run.status {
        Status::Faulted(f) => {
            assert_eq!(f.kind, nxtbal::vm::FaultKind::Arg, "{f}");
            assert!(f.message.contains("index 3 of an array of 1"), "{f}");
        }
        other => panic!("expected ERR_ARG, got {other:?}"),
    }
    assert_eq!(run.io.screen[0], "", "neither accel nor fail was drawn");
}

/// The expectations for tests/vm/fw129.nxc's out.txt, each from the lego-1.29 firmware source
/// (dlech/nxt-firmware, AT91SAM7S256/Source).
fn check_fw129(lines: &[String], world: &str) {
    let n: Vec<i64> = lines
        .iter()
        .map(|l| {
            l.parse()
                .unwrap_or_else(|_| panic!("{world}: {l:?} is a number"))
        })
        .collect();
    assert_eq!(n.len(), 15, "{world}: 15 lines, got {lines:?}");
    // c_cmd.c cCmdCtrl: VM_IDLE activates the program in one frame (StartTick = Tick) and waits
    // out the frame; VM_RUN_FREE interprets from the next, where OP_GETTICK reads
    // dTimerReadNoPoll(): at least StartTick + 1, so never 0.
    assert!(n[0] >= 1, "{world}: tick at the first instruction {}", n[0]);
    assert!(n[1] >= 1, "{world}: ticks since the start tick {}", n[1]);
    // c_cmd.c cCmdActivateProgram keeps the program's file open (ActiveProgHandle), taken by
    // d_loader.c dLoaderGetFreeHandle, the lowest FREE handle: 0 on an idle brick, so the
    // program's first CreateFile gets 1.
    assert_eq!(n[2], 1, "{world}: the first user file's handle");
    // c_cmd.c cCmdInterpOther OP_REPLACE on the outer array with an array as the new value
    // moves each of its elements (scalars) into an element of the outer array (an array):
    // cCmdInterpPolyUnop2's scalar case sets through SetProcArray[TC_ARRAY] = cCmdSetError,
    // whose NXT_BREAK is empty in release builds (c_cmd.h): the element stays 0.
    assert_eq!(n[3], 0, "{world}: grid[1][2] after grid[1][2] = 7");
    // ... while a 1-D element write goes through cCmdInterpPolyUnop2's scalar MOV.
    assert_eq!(n[4], 7, "{world}: row[2] after row[2] = 7");
    // c_cmd.c cCmdIOGetSet OP_GETOUT: field + 3 * IO_OUT_FPP >= IO_OUT_FIELD_COUNT, so
    // cCmdResolveIODataArg returns NULL and cCmdGetVal(NULL, ..) returns 0.
    assert_eq!(n[5], 0, "{world}: GetOutput on port 3");
    // c_cmd.c OP_WAIT: cCmdSleepClump(wait + IOMapCmd.Tick) wraps to Tick - 1 (ULONG), and
    // cCmdCheckRestQ wakes a clump when awakenTime <= currTime at the next frame's start.
    assert_eq!(n[6], 1, "{world}: Wait(0xFFFFFFFF) returned");
    assert_eq!(n[7], 1, "{world}: one frame later");
    // d_output.c dOutputSetSpeed: MotorTargetSpeed = Speed (an SBYTE);
    // dOutputTachoLimitControl: MotorActualSpeed = MotorTargetSpeed under REGSTATE_IDLE;
    // c_output.c cOutputUpdateIomap copies it to ActualSpeed. 200 is stored as the byte 0xC8.
    assert_eq!(n[8], 120, "{world}: ActualSpeed at power 120");
    assert_eq!(n[9], 200 - 256, "{world}: ActualSpeed at power 200");
    assert_eq!(n[10], 2, "{world}: the second user file's handle");
    // d_loader.c dLoaderWriteData: *pLen cut to the declared DataLength, Handle |= EOFEXSPECTED
    // (modules.h 0x8400); c_cmd.c cCmdWrapFileWrite returns LOADER_ERR of it.
    assert_eq!(n[11], 0x8400, "{world}: writing 6 bytes into a 4-byte file");
    assert_eq!(n[12], 4, "{world}: bytes written up to the file's end");
    // d_loader.c dLoaderDelete → dLoaderDeleteFilePtr → dLoaderCheckFiles: another BUSY or
    // DOWNLOADING handle on the file gives FILEISBUSY (modules.h 0x8B00).
    assert_eq!(n[13], 0x8B00, "{world}: deleting an open file");
    // ... and SUCCESS once it is closed (a short normal file is dropped at close: then
    // FILENOTFOUND would do as well, so only "no longer busy" is asserted).
    assert_ne!(n[14], 0x8B00, "{world}: deleting it once closed");
}

#[test]
fn the_firmware_carries_on_and_gives_its_own_numbers_headless() {
    check_fw129(&run_golden(&fixture("fw129")), "headless");
}

#[test]
fn the_firmware_carries_on_and_gives_its_own_numbers_on_the_virtual_brick() {
    let mut fw = nxtbal::virtual_brick::Firmware::from_config(&nxtbal::config::Config::seed());
    fw.flash_mut().put("fw129.rxe", &fixture("fw129")).unwrap();
    let mut start = vec![0x80, 0x00];
    start.extend(b"fw129.rxe");
    start.resize(22, 0);
    fw.handle(&start);
    assert_eq!(fw.program(), Some("fw129.rxe"), "{:?}", fw.last_outcome());
    fw.advance_to(2.0);
    assert!(fw.program().is_none(), "{:?}", fw.last_outcome());
    assert_eq!(
        fw.flash().open_handles(),
        0,
        "the program's own handle is closed"
    );
    let out = fw.flash().contents("out.txt").expect("out.txt was written");
    let lines: Vec<String> = String::from_utf8(out.to_vec())
        .unwrap()
        .split("\r\n")
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect();
    check_fw129(&lines, "virtual brick");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn fw129_compiled_by_nbc_gives_the_firmware_values() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("fw129.rxe");
    let status = std::process::Command::new("nbc")
        .arg("-sm-")
        .arg(format!("-O={}", out.display()))
        .arg(dir().join("fw129.nxc"))
        .status()
        .expect("nbc runs");
    assert!(status.success(), "nbc compiles fw129.nxc");
    check_fw129(
        &run_golden(&std::fs::read(&out).unwrap()),
        "headless, fresh nbc",
    );
}

/// tests/vm/sound.nxc's out.txt, from the lego-1.29 source.
fn check_sound(lines: &[String], world: &str) {
    // c_cmd.c cCmdWrapIOMapWrite → c_loader.c IOMAPWRITE: SetSoundVolume(3) writes IOMAPSOUND's
    // Volume (c_sound.iom, offset 29) and reads back through IOMapRead.
    // c_cmd.c cCmdWrapSoundPlayFile: always NO_ERR; Volume = the call's volume, capped at 4.
    let want = ["3", "0", "2", "0", "4"];
    assert_eq!(lines, want, "{world}: volume, play, volume, play, volume");
}

#[test]
fn a_program_that_plays_a_sound_file_at_start_up_runs_and_logs_it() {
    let program = Arc::new(Program::load(&fixture("sound")).unwrap());
    let run = run_headless(
        program,
        HeadlessSettings::default(),
        VmSettings::default(),
        1_000,
        0,
    );
    assert_eq!(run.status, Status::Finished);
    let out = String::from_utf8(run.io.files["out.txt"].bytes.clone()).unwrap();
    let lines: Vec<String> = out
        .split("\r\n")
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect();
    check_sound(&lines, "headless");
    let played: Vec<(&str, bool, u8)> = run
        .io
        .sound_files
        .iter()
        .map(|f| (f.name.as_str(), f.looped, f.volume))
        .collect();
    assert_eq!(played, [("! Startup.rso", false, 2), ("tune.rmd", true, 4)]);

    let mut fw = nxtbal::virtual_brick::Firmware::from_config(&nxtbal::config::Config::seed());
    fw.flash_mut().put("sound.rxe", &fixture("sound")).unwrap();
    let mut start = vec![0x80, 0x00];
    start.extend(b"sound.rxe");
    start.resize(22, 0);
    fw.handle(&start);
    fw.advance_to(1.0);
    assert!(fw.program().is_none(), "{:?}", fw.last_outcome());
    let out = fw.flash().contents("out.txt").expect("out.txt was written");
    let lines: Vec<String> = String::from_utf8(out.to_vec())
        .unwrap()
        .split("\r\n")
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect();
    check_sound(&lines, "virtual brick");
    assert_eq!(
        fw.sound_files(),
        [
            ("! Startup.rso".to_string(), false, 2),
            ("tune.rmd".to_string(), true, 4)
        ]
    );
}

/// tests/vm/NAME.nxc compiled by nbc now, as tests/vm/make_expected.sh compiles the fixtures.
fn nbc_compile(name: &str) -> Vec<u8> {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join(format!("{name}.rxe"));
    let status = std::process::Command::new("nbc")
        .arg("-sm-")
        .arg(format!("-O={}", out.display()))
        .arg(dir().join(format!("{name}.nxc")))
        .status()
        .expect("nbc runs");
    assert!(status.success(), "nbc compiles {name}.nxc");
    std::fs::read(&out).unwrap()
}

/// The A/D values tests/vm/input.nxc runs on: S1 183 (a pressed touch sensor), S2 600, S3 20,
/// S4 1023 (nothing pulling the input down).
fn input_world() -> HeadlessSettings {
    let mut settings = HeadlessSettings::default();
    for (s, raw) in settings.sensors.iter_mut().zip([183, 600, 20, 1023]) {
        s.raw = raw;
    }
    settings
}

/// The expectations for tests/vm/input.nxc's out.txt, each from the lego-1.29 source
/// (AT91SAM7S256/Source: c_input.c, c_input.h, c_cmd.c). Abbreviations: CalcValues is
/// c_input.c cInputCalcSensorValues, CalcValue cInputCalcSensorValue, FullScale
/// cInputCalcFullScale, Ctrl cInputCtrl.
fn check_input(lines: &[String], world: &str) {
    let n: Vec<i64> = lines
        .iter()
        .map(|l| {
            l.parse()
                .unwrap_or_else(|_| panic!("{world}: {l:?} is a number"))
        })
        .collect();
    assert_eq!(n.len(), 37, "{world}: 37 lines, got {lines:?}");
    let want: [(usize, i64, &str); 37] = [
        // c_cmd.c cCmdResetDevices: NO_SENSOR, ADRaw = SensorRaw = SensorValue = 0 at the
        // start; CalcValues' default case computes nothing for NO_SENSOR.
        (1, 0, "unconfigured S1 Raw (A/D 183)"),
        (2, 0, "unconfigured S4 Raw (A/D 1023)"),
        (3, 0, "unconfigured S2 Normalized"),
        (4, 0, "unconfigured S3 Scaled"),
        // CalcValues SWITCH: ADRaw = the A/D value, no full scale, so SensorRaw = A/D.
        (5, 183, "touch Raw"),
        (6, 183, "touch Normalized"),
        // CalcValue, Slope 0: not above THRESHOLD_FALSE (1023*45/100 = 460), so TRUE.
        (7, 1, "touch pressed, BOOLEANMODE"),
        // CalcValue RAWMODE: SensorValue = SensorRaw.
        (8, 183, "touch RAWMODE"),
        // CalcValue PCTFULLSCALEMODE: 183 * 100 / SENSOR_RESOLUTION (1023) = 17.
        (9, 17, "touch PCTFULLSCALEMODE"),
        // CalcValue: 1023 > THRESHOLD_FALSE, FALSE: a released touch reads 0.
        (10, 0, "touch released, BOOLEANMODE"),
        (11, 1023, "touch released Raw"),
        // CalcValues LIGHT_ACTIVE: FullScale(600, NEWLIGHTSENSORMIN 800/(5000/1023) = 200,
        // NEWLIGHTSENSORPCTDYN (900-200)*100/1023 = 68, inverted): 400*100/68 = 588,
        // 1023 - 588 = 435.
        (12, 435, "light Normalized"),
        (13, 435, "light RAWMODE"),
        // PCTFULLSCALEMODE: 435 * 100 / 1023 = 42.
        (14, 42, "light PCTFULLSCALEMODE"),
        // 435 is not above THRESHOLD_FALSE (460): TRUE.
        (15, 1, "light BOOLEANMODE"),
        // FullScale: 20 < 200, so 0; * 100 / 68 = 0; inverted: 1023.
        (16, 1023, "inactive light below its zero, Normalized"),
        (17, 100, "inactive light PCTFULLSCALEMODE"),
        (18, 0, "inactive light BOOLEANMODE"),
        // CELSIUSMODE: (ULONG)(435 * 900) / 1023 - 200 = 382 - 200 = 182.
        (19, 182, "light CELSIUSMODE"),
        // FAHRENHEITMODE: 182, then (180 * 182) / 100 + 320 = 647.
        (20, 647, "light FAHRENHEITMODE"),
        // CELSIUSMODE of 20: 20 * 900 / 1023 - 200 = -183 in the SWORD.
        (21, -183, "touch CELSIUSMODE at A/D 20"),
        // FAHRENHEITMODE: (ULONG)(SWORD)-183 = 4294967113; 180 * it (mod 2^32) = 4294934356;
        // / 100 = 42949343; + 320 = 42949663; as an SWORD (its low 16 bits): 23583.
        (
            22,
            23583,
            "touch FAHRENHEITMODE at A/D 20 (the ULONG wraps)",
        ),
        // CalcValues REFLECTION: FullScale(600, REFLECTIONSENSORMIN 1906/4 = 476,
        // REFLECTIONSENSORPCTDYN (899-476)*100/1023 = 41, inverted): 124*100/41 = 302, 721.
        (23, 721, "reflection Normalized"),
        // Ctrl: cInputSetupType sets InvalidTimer = INVALID_RELOAD_SOUND (300) for SOUND_DB.
        (24, 1, "sound after 150 ms: invalid"),
        (25, 0, "sound after 350 ms: valid"),
        // FullScale(600, NEWSOUNDSENSORMIN 650/4 = 162, NEWSOUNDSENSORPCTDYN
        // (1018-162)*100/1023 = 83, inverted): 438*100/83 = 527, 1023 - 527 = 496.
        (26, 496, "sound Normalized"),
        // INVALID_RELOAD_NORMAL (20) for LIGHT_INACTIVE.
        (27, 1, "light after 10 ms: invalid"),
        (28, 0, "light after 25 ms: valid"),
        // TRANSITIONCNTMODE counts a change of the boolean; the count is cleared by the
        // program only (ClearSensor writes ScaledValue).
        (29, 0, "transition counter cleared, boolean steady"),
        // Ctrl on a type change clears InputDebounce but not SensorBoolean (TRUE from the
        // touch): the light's 1023 is FALSE, a change, counted.
        (30, 1, "transition counter after TOUCH -> LIGHT_ACTIVE"),
        (31, 2, "transition counter after LIGHT_ACTIVE -> TOUCH"),
        // PERIODCOUNTERMODE counts on the second edge (++EdgeCnt > 1) when FALSE, but Ctrl
        // clears EdgeCnt on each type change: three changes, three first edges, no count.
        (32, 0, "period counter across three type changes"),
        // CalcValue, Slope 10: 1023 > ACTUAL_AD_RES - Slope, FALSE.
        (33, 0, "slope 10 at A/D 1023"),
        // Slope 30: 20 < Slope, TRUE.
        (34, 1, "slope 30 at A/D 20"),
        // RAWMODE writes SensorValue at every pass: a cleared value comes back.
        (35, 183, "raw value after ClearSensor"),
        // CalcValues LOWSPEED: nothing computed, ADRaw stays the touch's.
        (36, 183, "LOWSPEED Raw"),
        // CalcValues default (NO_SENSOR): SensorRaw stays the light's (FullScale of 600).
        (37, 435, "NO_SENSOR after a light, Normalized"),
    ];
    for (line, value, what) in want {
        assert_eq!(n[line - 1], value, "{world}: line {line}, {what}");
    }
}

/// tests/vm/tempcolor.nxc on [`input_world`]: the RCX temperature sensor through c_input.c
/// TempConvTable, and a colour type with no colour sensor attached. TempConvTable[i] is the
/// table's entry i (lego-1.29 c_input.c, counted from 0).
fn check_tempcolor(lines: &[String], world: &str) {
    let n: Vec<i64> = lines.iter().map(|l| l.parse().unwrap()).collect();
    let want: [(usize, i64, &str); 12] = [
        // cInputCalcSensorValues TEMPERATURE: ADRaw is the A/D value itself ...
        (1, 600, "temperature Raw"),
        // ... within 290..=928, TempConvTable[600 - 197] = 210, + 200 = 410, * 1023 / 900 = 466.
        (2, 466, "temperature Normalized"),
        // cInputCalcSensorValue CELSIUSMODE: 466 * 900 / 1023 = 409, - 200 = 209 (20.9 °C).
        (3, 209, "temperature Celsius"),
        // FAHRENHEITMODE: 209, then 180 * 209 / 100 = 376, + 320 = 696 (69.6 °F).
        (4, 696, "temperature Fahrenheit"),
        // A/D 20 is raised to 290: TempConvTable[93] = 700, + 200 = 900, -> 1023; 1023 * 900 /
        // 1023 - 200 = 700.
        (5, 700, "temperature Celsius below the table"),
        // A/D 1023 is lowered to 928: TempConvTable[731] = -200, + 200 = 0, -> 0; -200.
        (6, -200, "temperature Celsius above the table"),
        // cInputSetupType COLORFULL: CalibrationState = SENSORCAL; cInputCtrl runs
        // cInputCalcSensorValues while InvalidTimer counts; cInputInitColorSensor's first step
        // returns dInputCheckColorStatus, FALSE at A/D 1023 (d_input.r CHECKColorState: above
        // 50), so SENSOROFF, which reloads InvalidTimer (INVALID_RELOAD_COLOR) and keeps
        // INVALID_DATA every frame.
        (7, 1, "colour type with no sensor after 1 s: invalid"),
        // Nothing is computed: ADRaw keeps the temperature type's 1023.
        (8, 1023, "colour type Raw"),
        // cInputSetupType from COLORFULL to NO_SENSOR: *pType = COLOREXIT; its
        // cInputInitColorSensor fails too and sets NO_SENSOR, which the next frame's setup turns
        // into COLOREXIT again: both values, nothing else.
        (
            9,
            3,
            "the type after leaving a colour type: COLOREXIT and NO_SENSOR in turn",
        ),
        (10, 1, "leaving a colour type with no sensor: invalid"),
        // A program's new type (SWITCH) is set up as any: INVALID_RELOAD_NORMAL, then valid.
        (11, 1, "type after SetSensorType(TOUCH)"),
        (12, 0, "touch after ResetSensor: valid"),
    ];
    assert_eq!(n.len(), want.len(), "{world}: {lines:?}");
    for (line, value, what) in want {
        assert_eq!(n[line - 1], value, "{world}: line {line}, {what}");
    }
}

#[test]
fn the_temperature_table_and_a_missing_colour_sensor_read_as_c_input_c() {
    check_tempcolor(
        &run_golden_with(&fixture("tempcolor"), input_world()),
        "headless",
    );
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn tempcolor_compiled_by_nbc_gives_the_firmware_values() {
    check_tempcolor(
        &run_golden_with(&nbc_compile("tempcolor"), input_world()),
        "nbc",
    );
}

#[test]
fn the_input_module_computes_each_type_and_mode_as_c_input_c() {
    check_input(
        &run_golden_with(&fixture("input"), input_world()),
        "headless",
    );
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn input_compiled_by_nbc_gives_the_firmware_values() {
    let bytes = nbc_compile("input");
    check_input(
        &run_golden_with(&bytes, input_world()),
        "headless, fresh nbc",
    );
}

/// `lines`, a program's output, line by line against `want` (each expected line with what it
/// checks), in `world`.
fn assert_lines(lines: &[String], want: &[(&str, &str)], world: &str) {
    assert_eq!(lines.len(), want.len(), "{world}: {lines:?}");
    for (i, (got, (value, what))) in lines.iter().zip(want).enumerate() {
        assert_eq!(got, value, "{world}: line {}: {what}", i + 1);
    }
}

/// The expectations for tests/vm/convert.nxc's out.txt, from the lego-1.29 source
/// (AT91SAM7S256/Source/c_cmd.c). A MOV with a float source or destination goes through
/// cCmdInterpPolyUnop2's float case: cCmdGetValFlt, then cCmdSetValFlt, which stores
/// `*(ULONG*)pVal = NewVal` for TC_SLONG and TC_ULONG, `(UWORD)NewVal` for the words and
/// `(UBYTE)NewVal` for the bytes (all truncating toward zero); an SLONG then reads the ULONG's
/// bits. NXC's float products are a float MUL into a float temporary, then that MOV.
fn check_convert(lines: &[String], world: &str) {
    let want: [(&str, &str); 17] = [
        (
            "-1294967296",
            "3e9 into an SLONG: (ULONG)3e9 = 3000000000, read signed",
        ),
        (
            "3000000000",
            "3e9 into a ULONG (NumToStr prints a ULONG with %u)",
        ),
        ("-2147483648", "2^31 into an SLONG"),
        ("4294967040", "2^32 - 256 into a ULONG"),
        ("40000", "40000.9 into a UWORD: (UWORD) truncates"),
        (
            "-25536",
            "40000.9 into an SWORD: stored as the UWORD 40000, read signed",
        ),
        ("200", "200.7 into a UBYTE"),
        (
            "-56",
            "200.7 into an SBYTE: stored as the UBYTE 200, read signed",
        ),
        (
            "-1094967296",
            "1.6e9 * 2 into an SLONG: (ULONG)3.2e9 read signed",
        ),
        ("4000000000", "1.6e9 * 2.5 into a ULONG"),
        // OP_STRINGTONUM: sscanf "%f", then cCmdSetValFlt into NXC's SLONG temporary.
        ("-1294967296", "StrToNum(\"3000000000\") into an SLONG"),
        (
            "4000000000",
            "StrToNum(\"4000000000\"), its SLONG bits moved into a ULONG",
        ),
        ("12", "12.9 into an SLONG truncates"),
        // cCmdGetValFlt TC_ULONG: (ULONG) to float, exact for 4e9; OP_NUMTOSTRING "%.2f"
        // with both trailing zeros dropped ("%.0f").
        ("4000000000", "a ULONG 4e9 into a float"),
        ("-1", "an SLONG -1 into a float"),
        // cCmdGetSWord sign-extends to a ULONG; cCmdSetLong stores it.
        ("4294967295", "an SWORD -1 into a ULONG"),
        ("65535", "a UWORD 65535 into an SLONG"),
    ];
    assert_lines(lines, &want, world);
}

#[test]
fn floats_reach_integers_as_c_cmd_c_converts_them() {
    check_convert(&run_golden(&fixture("convert")), "headless");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn convert_compiled_by_nbc_gives_the_firmware_values() {
    let bytes = nbc_compile("convert");
    check_convert(&run_golden(&bytes), "headless, fresh nbc");
}

#[test]
fn the_virtual_bricks_touch_and_light_sensors_read_as_the_firmware_computes() {
    let mut config = nxtbal::config::Config::seed();
    config.virtual_brick.touch_port = 2;
    config.virtual_brick.touch_presses = vec![[0.5, 0.7], [1.0, 1.2], [1.5, 1.7]];
    config.virtual_brick.light_port = 3;
    config.virtual_brick.light_floor_pct = 30.0;
    let mut fw = nxtbal::virtual_brick::Firmware::from_config(&config);
    fw.flash_mut().put("touch.rxe", &fixture("touch")).unwrap();
    let mut start = vec![0x80, 0x00];
    start.extend(b"touch.rxe");
    start.resize(22, 0);
    fw.handle(&start);
    assert_eq!(fw.program(), Some("touch.rxe"), "{:?}", fw.last_outcome());
    fw.advance_to(3.0);
    assert!(fw.program().is_none(), "{:?}", fw.last_outcome());
    let out = fw.flash().contents("out.txt").expect("out.txt was written");
    let n: Vec<i64> = String::from_utf8(out.to_vec())
        .unwrap()
        .split("\r\n")
        .filter(|l| !l.is_empty())
        .map(|l| l.parse().unwrap())
        .collect();
    assert_eq!(n.len(), 5, "{n:?}");
    // SetSensorTouch: SWITCH, BOOLEANMODE; released the input reads 1023, above
    // THRESHOLD_FALSE (c_input.c cInputCalcSensorValue): 0.
    assert_eq!(n[0], 0, "touch released {n:?}");
    // SetSensorLight: LIGHT_ACTIVE, PCTFULLSCALEMODE: the world's A/D for a 30 % floor is 687;
    // cInputCalcFullScale (zero 200, 68 %): 487 * 100 / 68 = 716, 1023 - 716 = 307;
    // 307 * 100 / 1023 = 30.
    assert_eq!(n[1], 30, "light over a 30 % floor");
    // Pressed at 0.5 s, released at 0.7 s on the brick's clock: the A/D value reaches the input
    // module within 2 frames (the AVR exchange on odd frames), the program the frame after.
    assert!((495..=506).contains(&n[2]), "press seen at {} ms", n[2]);
    assert!((695..=706).contains(&n[3]), "release seen at {} ms", n[3]);
    // TRANSITIONCNTMODE counts each change of the boolean (presses 200 ms apart, more than
    // DEBOUNCERELOAD's 100 frames): two presses, four edges.
    assert_eq!(n[4], 4, "transitions over two presses");
}

/// The glyph of `c` in the firmware's font (Font.txt, LEGO 1.29: 6 columns per item from ' ',
/// bit 0 the top row), copied here from the source as the expectation.
fn font_glyph(c: u8) -> [u8; 6] {
    match c {
        b' ' => [0x00; 6],
        b'A' => [0x7E, 0x11, 0x11, 0x11, 0x7E, 0x00],
        b'B' => [0x7F, 0x49, 0x49, 0x49, 0x36, 0x00],
        b'X' => [0x63, 0x14, 0x08, 0x14, 0x63, 0x00],
        b'D' => [0x7F, 0x41, 0x41, 0x41, 0x3E, 0x00],
        b'E' => [0x7F, 0x49, 0x49, 0x49, 0x41, 0x00],
        b'G' => [0x3E, 0x41, 0x49, 0x49, 0x7A, 0x00],
        0x7F => [0x10, 0x20, 0x40, 0x38, 0x07, 0x00],
        _ => panic!("no expectation for {c:#x}"),
    }
}

/// display.nxc, phase by phase (100 ms apart). The buffer is `IOMapDisplay.Normal`: byte
/// `line * 100 + x`, bit `row % 8`, row = 63 − y (`TRANSLATE_Y`, c_cmd_drawing.inc).
#[test]
fn display_calls_draw_what_the_firmware_draws() {
    let program = Arc::new(Program::load(&fixture("display")).unwrap());
    let mut vm = Vm::new(
        program,
        HeadlessIo::new(HeadlessSettings::default()),
        VmSettings::default(),
    );
    let column = |vm: &Vm<HeadlessIo>, line: usize, x: usize| -> [u8; 6] {
        let b = vm.io.display.bytes();
        b[line * 100 + x..line * 100 + x + 6].try_into().unwrap()
    };
    let on = |vm: &Vm<HeadlessIo>, pts: &[(usize, usize)]| {
        for &(x, y) in pts {
            assert!(vm.io.display.pixel(x, y), "pixel ({x}, {y}) set");
        }
    };
    let off = |vm: &Vm<HeadlessIo>, pts: &[(usize, usize)]| {
        for &(x, y) in pts {
            assert!(!vm.io.display.pixel(x, y), "pixel ({x}, {y}) clear");
        }
    };

    // Phase 1: text. c_cmd_drawing.inc cCmdDrawString copies each glyph's 6 columns whole
    // into the text line of row 63 − y; Font.txt gives the columns.
    vm.run_ms(50);
    // Seven glyphs and nothing else: A 18 + B 20 + X 13 + D 18 + E 18 + DEL 9 + G 18 bits set
    // (Font.txt). "F" at y = 64 and y = −1 (255 as a byte) land on line >= TEXTLINES: nothing.
    assert_eq!(vm.io.display.lit(), 114);
    assert_eq!(column(&vm, 0, 0), font_glyph(b'A'));
    // TRANSLATE_Y: A's first column 0x7E has bit 0 (row 0, y 63) clear, bit 1 (y 62) set.
    off(&vm, &[(0, 63)]);
    on(&vm, &[(0, 62)]);
    // cCmdDrawString: ^A (Item = 1 − ' ' wraps, >= Items) draws nothing and does not move the
    // destination, so 'B' lands at x 12.
    assert_eq!(column(&vm, 0, 12), font_glyph(b'B'));
    // ... but it counts its width against the edge: at x 82, ^A ^A reach 88, 94, and 'C'
    // would reach 100 >= DISPLAY_WIDTH, so the string ends before it.
    assert!(vm.io.display.bytes()[82..100].iter().all(|&b| b == 0));
    // "XY" at 88: X ends at 94 < 100, Y would end at 100: X only; "X" at 94 not at all.
    assert_eq!(column(&vm, 1, 88), font_glyph(b'X'));
    assert!(vm.io.display.bytes()[194..200].iter().all(|&b| b == 0));
    // cCmdWrapDrawText casts X and Y to UBYTE: (262, 296) draws at (6, 40), line 2.
    assert_eq!(column(&vm, 2, 6), font_glyph(b'D'));
    // y 44: row 19, (19 & 0xF8) / 8 = line 2, the line's top row, not row 19.
    assert_eq!(column(&vm, 2, 30), font_glyph(b'E'));
    // 0x7F is the font's last item (95 < 96 items); 0x80 is past it and moves nothing.
    assert_eq!(column(&vm, 3, 0), font_glyph(0x7F));
    assert_eq!(column(&vm, 3, 6), font_glyph(b'G'));
    // The text view (`screen`, a character per 6 pixels) places the same characters by the
    // same rules.
    assert_eq!(vm.io.screen[0], "A B");
    assert_eq!(vm.io.screen[1], format!("{:14}X", ""));
    assert_eq!(vm.io.screen[2], " D   E");
    assert_eq!(vm.io.screen[3], "\u{7f}G");
    assert_eq!(vm.io.screen[4..], ["", "", "", ""]);

    // Phase 2: points and lines (cCmdDrawLine, cCmdSetPixel, cDisplaySetPixel).
    vm.run_ms(100);
    // DRAW_OPT_CLEAR_WHOLE_SCREEN erased phase 1 (cCmdClearScreenIfNeeded): 1 point + 11 + 5
    // + 5 line pixels.
    assert_eq!(vm.io.display.lit(), 22);
    on(&vm, &[(0, 0)]);
    // (10,10)-(20,13), x dominant: ax = 20, ay = 6, d starts at 6 − 10 = −4 and y steps when
    // d >= 0, worked by hand from cCmdDrawLine.
    let line = [
        (10, 10),
        (11, 10),
        (12, 11),
        (13, 11),
        (14, 11),
        (15, 12),
        (16, 12),
        (17, 12),
        (18, 12),
        (19, 13),
        (20, 13),
    ];
    on(&vm, &line);
    off(&vm, &[(11, 11), (19, 12)]);
    // (95,60)-(105,62): d = 4 − 10 = −6; x 100..105 fall off the right edge
    // (cDisplaySetPixel's X < DISPLAY_WIDTH).
    on(&vm, &[(95, 60), (96, 60), (97, 60), (98, 61), (99, 61)]);
    // (250,5)-(260,5): x 256..260 are 0..4 as bytes (cCmdSetPixel's (UBYTE)X), 250..255 clip.
    on(&vm, &[(0, 5), (1, 5), (2, 5), (3, 5), (4, 5)]);
    off(&vm, &[(5, 5)]);

    // Phase 3: RectOut(40, 20, 5, 3) and circles, after a clear.
    vm.run_ms(100);
    // cCmdDrawRect: the 6 × 4 outline from (40,20) to (45,23), 16 pixels; the circles 16 and 4.
    assert_eq!(vm.io.display.lit(), 36);
    on(
        &vm,
        &[(40, 20), (45, 20), (40, 23), (45, 23), (42, 23), (45, 21)],
    );
    off(&vm, &[(42, 21), (46, 23), (40, 24)]);
    // cCmdWrapDrawCircle, radius 3, by hand: (x, y) = (0,3), (1,3), (2,2), (3,1), (3,0), each
    // mirrored four ways: 16 pixels around (20, 40), the centre not among them.
    let mut ring = Vec::new();
    for (dx, dy) in [(0i32, 3i32), (1, 3), (2, 2), (3, 1), (3, 0)] {
        for (sx, sy) in [(1, 1), (-1, -1), (1, -1), (-1, 1)] {
            ring.push(((20 + sx * dx) as usize, (40 + sy * dy) as usize));
        }
    }
    on(&vm, &ring);
    off(&vm, &[(20, 40), (22, 43), (23, 42)]);
    // Radius 2 at (0,0): (0,2), (1,2), (2,1), (2,0) and mirrors; the mirrors at x < 0 are
    // 255.. as bytes and those at y < 0 are rows 64.., both clipped: 4 pixels.
    on(&vm, &[(0, 2), (1, 2), (2, 1), (2, 0)]);

    // Phase 4: SetScreenMode(SCREEN_MODE_RESTORE) (cCmdWrapSetScreenMode,
    // cCmdRestoreDefaultScreen) erases what the program drew.
    vm.run_ms(100);
    assert_eq!(vm.io.display.lit(), 0);

    // Phase 5: PointOut (5,5), (6,6); then (7,7) with DRAW_OPT_CLEAR_EXCEPT_STATUS_SCREEN
    // (0x02, within DRAW_OPT_CLEAR_MODE: erases all in 1.29); then (8,8) with 0x04, outside
    // DRAW_OPT_CLEAR_MODE: no clear.
    vm.run_ms(100);
    assert_eq!(vm.io.display.lit(), 2);
    off(&vm, &[(5, 5), (6, 6)]);
    on(&vm, &[(7, 7), (8, 8)]);

    // Phase 6: a line along y 60, then " " at (0, 56): cCmdDrawString replaces the 6 whole
    // columns of line 0, so 6 of the line's 100 pixels go.
    vm.run_ms(100);
    assert_eq!(column(&vm, 0, 0), font_glyph(b' '));
    assert_eq!(vm.io.display.lit(), 94);
    off(&vm, &[(0, 60), (5, 60)]);
    on(&vm, &[(6, 60), (99, 60)]);

    // The program ends; the screen keeps what it drew (the firmware's UI would redraw its own).
    vm.run_ms(200);
    assert_eq!(*vm.status(), Status::Finished);
    assert_eq!(vm.io.display.lit(), 94);
}

#[test]
fn vm_run_saves_the_screen_as_a_png() {
    let out = tempfile::tempdir().unwrap();
    let png_path = out.path().join("screen.png");
    nxtbal()
        .args(["vm", "run"])
        .arg(dir().join("fixtures/display.rxe"))
        .args(["--duration", "1", "--json", "--out"])
        .arg(out.path())
        .arg("--screen")
        .arg(&png_path)
        .assert()
        .success();
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&png_path).unwrap(),
    ));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (100, 64));
    let channels = info.line_size / info.width as usize;
    let dark = |x: usize, row: usize| buf[row * info.line_size + x * channels] < 128;
    // display.nxc leaves the line along y 60 (row 3) without its first 6 pixels.
    assert!(dark(6, 3) && dark(99, 3));
    assert!(!dark(0, 3) && !dark(6, 2) && !dark(6, 4));
    let lit = (0..64)
        .flat_map(|r| (0..100).map(move |x| (x, r)))
        .filter(|&(x, r)| dark(x, r))
        .count();
    assert_eq!(lit, 94);
}

/// The fixture `name` run headless on the default world for `ms` until it ends: the VM and
/// its out.txt's lines as numbers.
fn run_to_end(name: &str, ms: u32) -> (Vm<HeadlessIo>, Vec<i64>) {
    let program = Arc::new(Program::load(&fixture(name)).unwrap());
    let mut vm = Vm::new(
        program,
        HeadlessIo::new(HeadlessSettings::default()),
        VmSettings::default(),
    );
    vm.run_ms(ms);
    assert_eq!(*vm.status(), Status::Finished, "{name}");
    let end = vm.io.end_of_run();
    let out = String::from_utf8(end.files.get("out.txt").unwrap().bytes.clone()).unwrap();
    let v = out
        .split("\r\n")
        .filter(|l| !l.is_empty())
        .map(|l| l.parse().unwrap())
        .collect();
    (vm, v)
}

/// dispmap.nxc: Display.mod's Normal and Popup buffers through IOMapRead and IOMapWrite
/// (NXC's GetDisplayNormal/SetDisplayNormal, GetDisplayPopup/SetDisplayPopup: offsets
/// 119 + line * 100 + x and 919 + line * 100 + x, c_display.iom IOMAPDISPLAY).
#[test]
fn display_mod_reads_and_writes_the_screen_buffer() {
    let (vm, v) = run_to_end("dispmap", 300);
    // c_cmd_drawing.inc cCmdSetPixel: Y = TRANSLATE_Y(60) = 63 - 60 = 3; c_display.c
    // cDisplaySetPixel: Display[(3 / 8) * 100 + 5] |= 1 << (3 % 8), Display pointing at Normal
    // (cDisplayInit).
    assert_eq!(v[0], 8, "Normal[0][5] after PointOut(5, 60)");
    // DISP_BUFFER_P is Normal: the program's drawing never reaches Popup.
    assert_eq!(v[1], 0, "Popup[0][5]");
    // c_loader.c IOMAPWRITE copies the bytes into the map: Popup keeps them, Normal does not
    // get them.
    assert_eq!(v[2], 0xFF, "Popup[2][20] written");
    assert_eq!(v[3], 0, "Normal[2][20]");
    assert_eq!(v[4], 0x81, "Normal[7][10] written");
    // The byte written is the screen's: column 10, rows 56 and 63 (y 7 and 0 as programs
    // count), and the point drawn before it stays.
    assert!(vm.io.display.pixel(10, 7) && vm.io.display.pixel(10, 0));
    assert!(!vm.io.display.pixel(10, 1));
    assert!(vm.io.display.pixel(5, 60));
    assert_eq!(vm.io.display.lit(), 3);
}

/// commmap.nxc: Comm.mod's Bluetooth tables through IOMapRead (NXC's BTConnectionHandleNum,
/// BTConnectionStreamStatus, BTConnectionLinkQuality, BTDeviceCount, BTDeviceStatus: c_comm.iom
/// IOMAPCOMM offsets 8 + 31 i, 938 + 47 c, BtDeviceCnt 1889) on a brick with no connection.
#[test]
fn comm_mod_tables_read_as_a_brick_with_no_connection() {
    let (_, v) = run_to_end("commmap", 300);
    // c_comm.c cCommInit -> cCommClrConnTable -> CLEARConnEntry: HandleNr =
    // BLUETOOTH_HANDLE_UNDEFIEND (c_comm.h, 0xFF), StreamStatus and LinkQuality 0.
    assert_eq!(v[..4], [255; 4], "HandleNr of connections 0-3");
    assert_eq!(v[4], 0, "StreamStatus");
    assert_eq!(v[5], 0, "LinkQuality");
    // cCommInit: BtDeviceCnt = 0, every DeviceStatus BT_DEVICE_EMPTY (c_comm.iom, 0x00).
    assert_eq!(
        v[6..9],
        [0; 3],
        "BtDeviceCnt, DeviceStatus of entries 0 and 3"
    );
}

/// inputmap.nxc: Input.mod's fields that no opcode names, through IOMapRead and IOMapWrite
/// (c_input.iom IOMAPINPUT: INPUTSTRUCT[4] of 20 bytes, CustomZeroOffset +0, SensorRaw +4,
/// SensorBoolean +10, CustomPctFullScale +14; COLORSTRUCT[4] of 84 bytes at 80,
/// CalibrationState +80), every A/D at 1023 (the headless world's default).
#[test]
fn input_mod_serves_calibration_state_boolean_and_custom_scaling() {
    let (_, v) = run_to_end("inputmap", 400);
    // c_input.c cInputInit: memset(IOMapInput.Colors, 0, ...).
    assert_eq!(v[0], 0, "port 1's CalibrationState at power-on");
    // cInputCtrl, the frame after the type changed: cInputSetupType (COLORFULL) sets
    // CalibrationState = SENSORCAL (c_input.iom 0x01); the next frame's cInputCalcSensorValues
    // runs cInputInitColorSensor, whose dInputCheckColorStatus fails with no colour sensor on
    // the port: SENSOROFF (0x02).
    assert_eq!(
        v[1], 1,
        "SENSORCAL one frame after SetSensorType(COLORFULL)"
    );
    assert_eq!(v[2], 2, "SENSOROFF with no colour sensor");
    // cInputCalcSensorValues, LIGHT_ACTIVE: cInputCalcFullScale(1023, NEWLIGHTSENSORMIN 200,
    // NEWLIGHTSENSORPCTDYN 68, TRUE) = 1023 - min(823 * 100 / 68, 1023) = 0; then
    // cInputCalcSensorValue, slope 0: 0 < THRESHOLD_TRUE (c_input.h, 1023 * 55 / 100 = 562),
    // SensorBoolean TRUE.
    assert_eq!(v[3], 1, "a light sensor's SensorBoolean at A/D 1023");
    // IOMAPWRITE (c_loader.c) stores the bytes; cInputInit had set both to 0.
    assert_eq!(v[4], 700, "CustomZeroOffset read back");
    assert_eq!(v[5], 50, "CustomPctFullScale read back");
    // CUSTOM: cInputCalcFullScale(1023, 700, 50, FALSE) = (1023 - 700) * 100 / 50 = 646,
    // stored in SensorRaw; 646 > THRESHOLD_FALSE (1023 * 45 / 100 = 460): SensorBoolean FALSE.
    assert_eq!(v[6], 646, "a custom sensor's SensorRaw");
    assert_eq!(v[7], 0, "a custom sensor's SensorBoolean");
    assert_eq!(
        v[8], 646,
        "SensorNormalized(S3), the opcodes' NormalizedValue"
    );
}

/// deactivate.nxc: a program that writes TRUE into Command.mod's DeactivateFlag (c_cmd.iom
/// IOMAPCMD offset 31) through IOMapWrite is aborted at the start of the next frame: c_cmd.c
/// cCmdCtrl, VM_RUN_FREE: `if (IOMapCmd.DeactivateFlag == TRUE ...)` clears the flag, sets
/// VM_RESET1 and ProgStatus = PROG_ABORT before any instruction of that frame runs. So what it
/// wrote before stays and nothing after its Wait(5) runs.
#[test]
fn a_program_that_sets_deactivate_flag_is_aborted_at_the_next_frame() {
    let program = Arc::new(Program::load(&fixture("deactivate")).unwrap());
    let mut vm = Vm::new(
        program,
        HeadlessIo::new(HeadlessSettings::default()),
        VmSettings::default(),
    );
    vm.run_ms(50);
    assert_eq!(*vm.status(), Status::Aborted);
    // cCmdCtrl cleared the flag as it aborted.
    assert_eq!(
        vm.io.iomaps.map(nxtbal::vm::iomap::module::COMMAND)
            [nxtbal::vm::iomap::command::DEACTIVATE_FLAG],
        0
    );
    let end = vm.io.end_of_run();
    let out = &end.files.get("out.txt").unwrap().bytes;
    assert_eq!(out, b"1\r\n");
}

/// memmap.nxc: Command.mod's MemoryPool through IOMapRead and IOMapWrite: the program finds
/// its dataspace at OffsetDS, its dope vectors at OffsetDVA, reads its variables there and
/// writes them (c_cmd.iom IOMAPCMD: OffsetDS 24, OffsetDVA 26, MemoryPool at 52).
#[test]
fn command_mod_serves_the_running_programs_dataspace_in_the_pool() {
    let (_, v) = run_to_end("memmap", 2000);
    let file = fixture("memmap");
    let word = |at: usize| usize::from(u16::from_le_bytes([file[at], file[at + 1]]));
    // The file's header (the order cCmdReadFileHeader reads it in): DataspaceCount 16,
    // DataspaceSize 18, DSStaticSize 20, DynamicDefaults 24, DopeVectorOffset 32, clump
    // count 34; the TOC (4 bytes an entry) at 38, the defaults after it at an even offset.
    let (ds_count, ds_size, static_size) = (word(16), word(18), word(20));
    let (dyn_defaults, dva_offset, clumps) = (word(24), word(32), word(34));
    let defaults = 38 + ds_count * 4;
    let dva_in_file = defaults + dyn_defaults + dva_offset - static_size;
    let dv_count = word(dva_in_file + 4);
    // cCmdReadFileHeader: the clump records (CLUMP_REC, 28 bytes on the ARM) first, the
    // dataspace after them aligned to POOL_ALIGN (4); OffsetDS counts from IOMapCmd's start.
    let ods = 52 + (clumps * 28).div_ceil(4) * 4;
    assert_eq!(v[0] as usize, ods, "OffsetDS");
    // cCmdActivateProgram -> cCmdGrowDopeVectorArray(min(Count / 2, 200)): the DV array
    // moves to the pool's end, PoolSize aligned to 4 (SIZE_ULONG).
    let dva = ds_size.div_ceil(4) * 4;
    assert_eq!(v[1] as usize, ods + dva, "OffsetDVA");
    // magic's DSOffset in nbc's symbol file.
    let sym = std::fs::read_to_string(dir().join("fixtures").join("memmap.sym")).unwrap();
    let magic: i64 = sym
        .lines()
        .map(|l| l.split('\t').collect::<Vec<_>>())
        .find(|f| f.get(1) == Some(&"magic"))
        .and_then(|f| f[4].parse().ok())
        .unwrap();
    assert_eq!(v[2], magic, "magic's bytes at OffsetDS + its DSOffset");
    assert_eq!(
        v[3], 0x600D_F00D,
        "the value the program stored, read through the map"
    );
    assert_eq!(
        v[4], 0x1234_5678,
        "the variable after IOMapWrite into the pool"
    );
    // Dope vector 0 describes the DV array: its Offset in the dataspace, ElemSize
    // sizeof(DOPE_VECTOR) = 10, Count the file's plus the primed free ones.
    assert_eq!(v[5] as usize, dva, "DV 0's Offset");
    assert_eq!(v[6], 10, "DV 0's ElemSize");
    assert_eq!(
        v[7] as usize,
        dv_count + (dv_count / 2).min(200),
        "DV 0's Count"
    );
    // arr's eight bytes, found in the pool, and the dope vector pointing at them. nbc's code
    // starts with `arrinit __GraphicOutEmptyVars, 0, 256` (sdword[]: 1024 bytes), then
    // `arrinit arr, 0, 8`; neither array was allocated (NOT_AN_OFFSET), so cCmdDVArrayAlloc
    // puts each at the pool's end, aligned to 4: after the primed DV array, then after the
    // 1024 bytes.
    let dva_end = (dva + 10 * (dv_count + (dv_count / 2).min(200))).div_ceil(4) * 4;
    assert_eq!(v[8] as usize, dva_end + 1024, "arr's data in the dataspace");
    assert!(v[9] >= 1, "a dope vector points at arr's data");
    assert_eq!((v[10], v[11]), (1, 8), "arr's ElemSize and Count");
    assert_eq!(v[12], 0x55, "arr[2] after IOMapWrite into its data");
    // cCmdInitPool fills the pool with 0xDEADBEEF; nothing wrote its last word.
    assert_eq!(v[13], 0xDEAD_BEEFu32 as i32 as i64, "the pool's last word");
}

/// openfail.nxc: what a failed FileOpenRead, FileOpenWrite (CreateFile) or FileOpenAppend leaves
/// in its handle (c_cmd.c cCmdWrapFileOpenRead/Write/Append: the loader status's low byte), the
/// codes from modules.h.
#[test]
fn a_failed_open_gives_the_handle_the_loader_took() {
    let (_, v) = run_to_end("openfail", 1000);
    let want: [(i64, &str); 12] = [
        // The running program holds handle 0 (d_loader.c dLoaderOpenRead of the .rxe).
        (1, "out.txt's handle"),
        // dLoaderFind takes the lowest free handle (dLoaderGetFreeHandle: 2) and dLoaderFindNext
        // returns Handle | FILENOTFOUND; c_loader.c closes it, cCmdWrapFileOpenRead stores the
        // low byte.
        (0x8700, "missing file: FILENOTFOUND"),
        (2, "missing file: the handle the search took"),
        // dLoaderCreateFileHeader: ErrorCode |= FILEEXISTS, returned | Handle.
        (0x8F00, "existing file: FILEEXISTS"),
        (2, "existing file: handle"),
        // dLoaderFind: FILENAME_LENGTH (19) < strlen: Handle |= ILLEGALFILENAME.
        (0x9200, "name too long: ILLEGALFILENAME"),
        (2, "name too long: handle"),
        // dLoaderOpenAppend: dLoaderCheckDownload finds out.txt being written: Handle |
        // FILEISBUSY.
        (0x8B00, "append to a file being written: FILEISBUSY"),
        (2, "append to a file being written: handle"),
        // With handles 2..15 taken, dLoaderGetFreeHandle returns NOMOREHANDLES (0x8100, no
        // handle in its low byte), before any name is looked at.
        (0x8100, "no handle left: NOMOREHANDLES"),
        (0, "no handle left: handle 0"),
        (15, "the last handle taken (MAX_HANDLES 16)"),
    ];
    assert_eq!(v.len(), want.len(), "{v:?}");
    for (i, (value, what)) in want.iter().enumerate() {
        assert_eq!(v[i], *value, "line {}: {what}", i + 1);
    }
}

/// A RIC picture built here byte by byte (c_cmd_drawing.inc's IMG_OP structures, little-endian
/// UWORDs, each operation's OpSize counting the bytes after it).
fn test_picture() -> Vec<u8> {
    let words = |w: &[u16]| -> Vec<u8> { w.iter().flat_map(|v| v.to_le_bytes()).collect() };
    let mut ric = Vec::new();
    // IMG_OP_DESCRIPTION: Options 0, Width 16, Height 3 (ignored).
    ric.extend(words(&[8, 0, 0, 16, 3]));
    // IMG_OP_SPRITE at DataAddr 1: Rows 3, RowBytes 2, the rows top first.
    ric.extend(words(&[14, 1, 1, 3, 2]));
    ric.extend([0xF0, 0x0F, 0x81, 0x80, 0xFF, 0xFF]);
    // IMG_OP_COPYBITS: CopyOptions 0, DataAddr 1, Src (0, 0) 16 x 3, Dst (0, 0).
    ric.extend(words(&[18, 3, 0, 1, 0, 0, 16, 3, 0, 0]));
    // IMG_OP_PIXEL: X 0x1000 (variable 0, no map), Y 5.
    ric.extend(words(&[10, 4, 0, 0x1000, 5, 0]));
    // IMG_OP_VARMAP at DataAddr 2: MapCount 2, (0, 0) and (100, 50).
    ric.extend(words(&[14, 2, 2, 2, 0, 0, 100, 50]));
    // IMG_OP_PIXEL: X 0x1201 (variable 1 through map 2), Y 0.
    ric.extend(words(&[10, 4, 0, 0x1201, 0, 0]));
    ric
}

/// ric.nxc draws [`test_picture`] with GraphicOutEx(10, 20, "pic.ric", {30, 40}); the expected
/// screen is worked out here from the picture's bytes.
#[test]
fn draw_graphic_draws_a_ric_file_as_c_cmd_drawing_inc() {
    let program = Arc::new(Program::load(&fixture("ric")).unwrap());
    let mut io = HeadlessIo::new(HeadlessSettings::default());
    io.flash.put("pic.ric", &test_picture()).unwrap();
    let mut vm = Vm::new(program, io, VmSettings::default());
    vm.run_ms(300);
    assert_eq!(*vm.status(), Status::Finished);
    let out = String::from_utf8(vm.io.flash.contents("out.txt").unwrap().to_vec()).unwrap();
    let v: Vec<i64> = out.lines().map(|l| l.trim().parse().unwrap()).collect();
    // cCmdWrapDrawPicture: OPENREADLINEAR fails; the loader's error byte, FILENOTFOUND
    // (modules.h 0x8700), as the SBYTE status.
    assert_eq!(v[0], 0x87 - 0x100, "a missing picture");
    // The loop stops with ERR_FILE (c_cmd.iom, -3) when fewer than sizeof(IMG_OP_CORE) bytes
    // are left: a picture drawn to its end answers ERR_FILE.
    assert_eq!(v[1], -3, "a picture drawn whole");
    // cCmdCopyBitMapBits from (10, 20) up: the sprite's bottom row (Rows - 1 - sy, sy = 0)
    // first, bit 7 of each byte the leftmost pixel.
    let mut want = std::collections::BTreeSet::new();
    let rows: [[u8; 2]; 3] = [[0xFF, 0xFF], [0x81, 0x80], [0xF0, 0x0F]]; // bottom first
    for (sy, row) in rows.iter().enumerate() {
        for sx in 0..16 {
            if row[sx / 8] & (0x80 >> (sx % 8)) != 0 {
                want.insert((10 + sx, 20 + sy));
            }
        }
    }
    // cCmdResolveValue: 0x1000 is variable 0 with no map (30); 0x1201 is variable 1 (40)
    // through map 2: 0 + (40 - 0) * (50 - 0) / (100 - 0) = 20. Both offset by (10, 20).
    want.insert((40, 25));
    want.insert((30, 20));
    let mut got = std::collections::BTreeSet::new();
    for x in 0..100 {
        for y in 0..64 {
            if vm.io.display.pixel(x, y) {
                got.insert((x, y));
            }
        }
    }
    assert_eq!(got, want);
    assert_eq!(want.len(), 29);
}

/// regulation.nxc on stalled motors (no load speed 0: the encoders never count), so each
/// ActualSpeed follows from d_output.c by hand. Port A: OnFwdReg(50, speed regulation); B:
/// OnFwd(40) then Float; C: RAMPUP to 50 with a 100-count limit, unregulated.
#[test]
fn output_module_regulates_ramps_and_decays_as_d_output_c() {
    use nxtbal::vm::io::{out_field, Io};
    let program = Arc::new(Program::load(&fixture("regulation")).unwrap());
    let mut world = HeadlessSettings::default();
    world.motor.no_load_speed_deg_s = 0.0;
    let mut vm = Vm::new(program, HeadlessIo::new(world), VmSettings::default());
    let speed = |vm: &Vm<HeadlessIo>, port: usize| vm.io.output(port, out_field::ACTUAL_SPEED);
    // The flags are taken in frame U (1 or 2); dOutputSetSpeed zeroes RegulationTimeCount as
    // the target speed was 0, dOutputCtrl counts it up each frame and regulates when it
    // exceeds REGULATION_TIME (100): at U + 100, U + 201, U + 302, ...
    vm.run_ms(60);
    // A: REGSTATE_REGULATED: dOutputTachoLimitControl leaves ActualSpeed to the PID, which has
    // not run yet.
    assert_eq!(speed(&vm, 0), 0);
    assert_eq!(vm.io.output(0, out_field::RUN_STATE), 0x20, "RUNNING");
    // C: dOutputRampUpFunction starts at MIN_MOVEMENT_POWER (10); the increment is
    // (100 − 0) / (50 − 10) = 2 counts per step, never reached on a stalled motor, so
    // unregulated it steps once MotorRampUpCount exceeds 100: 11 from U + 101, 12 from U + 202.
    assert_eq!(speed(&vm, 2), 10);
    assert_eq!(vm.io.output(2, out_field::RUN_STATE), 0x10, "RAMPUP");
    assert_eq!(vm.io.applied_power(2), Some(10), "the ramp's PWM drives C");
    vm.run_ms(100); // t = 160
                    // A, first regulation, DeltaCaptureCount 0: PositionError = 0 − 0 + 50 = 50; P = 50 × 3
                    // (96 / REG_CONST_DIV) = 150 → 100; D = (50 − 0) × 1 = 50; AccError = (0 × 3 + 50) / 4 =
                    // 12, I = 12; (100 + 12 + 50) / 2 = 81.
    assert_eq!(speed(&vm, 0), 81);
    assert_eq!(vm.io.output(0, out_field::OVERLOAD), 0);
    assert_eq!(speed(&vm, 2), 11);
    vm.run_ms(100); // t = 260
                    // Second: PositionError = 50 − 0 + 50 = 100; P → 100; D = 50; AccError = (36 + 100) / 4
                    // = 34; (100 + 34 + 50) / 2 = 92.
    assert_eq!(speed(&vm, 0), 92);
    assert_eq!(vm.io.applied_power(0), Some(92), "the PID's PWM drives A");
    assert_eq!(speed(&vm, 2), 12);
    vm.run_ms(100); // t = 360
                    // Third: PositionError 150; AccError = (102 + 150) / 4 = 63; (100 + 63 + 50) / 2 = 106,
                    // over MAXIMUM_SPEED_FW: 100 and MotorOverloaded.
    assert_eq!(speed(&vm, 0), 100);
    assert_eq!(vm.io.output(0, out_field::OVERLOAD), 1);
    assert_eq!(speed(&vm, 2), 13);
    vm.run_ms(500);
    assert_eq!(*vm.status(), Status::Finished);
    let end = vm.io.end_of_run();
    let out = String::from_utf8(end.files.get("out.txt").unwrap().bytes.clone()).unwrap();
    let v: Vec<i64> = out
        .split("\r\n")
        .filter(|l| !l.is_empty())
        .map(|l| l.parse().unwrap())
        .collect();
    // B: unregulated, ActualSpeed = MotorTargetSpeed = 40 (dOutputTachoLimitControl).
    assert_eq!(v[0], 40);
    // After Float (UPDATE_MODE without MOTORON: dOutputSetSpeed IDLE), dOutputMotorIdleControl
    // takes one off per frame: 10 frames apart, 10 less.
    assert_eq!(v[3], 10, "the two reads are 10 ticks apart");
    assert_eq!(v[1] - v[2], 10);
    assert!(
        (28..=31).contains(&v[1]),
        "about 10 frames after Float: {}",
        v[1]
    );
    // 120 frames after Float the decay has reached 0 and stays there.
    assert_eq!(v[4], 0);
}

/// sync.nxc on stalled motors: OnFwdSync(OUT_AB, 50, 0), then at 350 ms OnFwdSync(OUT_AB, 50,
/// 50). The pair is regulated at A's regulations (U + 100, U + 201, ..., U the frame the flags
/// were taken, 1 or 2).
#[test]
fn synchronised_motors_follow_d_output_c() {
    use nxtbal::vm::io::{out_field, Io};
    let program = Arc::new(Program::load(&fixture("sync")).unwrap());
    let mut world = HeadlessSettings::default();
    world.motor.no_load_speed_deg_s = 0.0;
    let mut vm = Vm::new(program, HeadlessIo::new(world), VmSettings::default());
    let speeds =
        |vm: &Vm<HeadlessIo>| [0, 1].map(|p| vm.io.output(p, out_field::ACTUAL_SPEED) as u8 as i8);
    vm.run_ms(60);
    // RegulationMode is REGSTATE_SYNCHRONE, not IDLE: dOutputTachoLimitControl leaves
    // ActualSpeed to the synchronisation, which has not run yet.
    assert_eq!(speeds(&vm), [0, 0]);
    vm.run_ms(100); // t = 160
                    // dOutputSyncMotorPosition, turn 0: SyncTachoDif = 0 − 0 + 0, no correction: each motor
                    // at its target speed.
    assert_eq!(speeds(&vm), [50, 50]);
    vm.run_ms(180); // t = 340
    assert_eq!(speeds(&vm), [50, 50]);
    vm.run_ms(120); // t = 460, after the regulation at U + 403
                    // Turn 50, block counts 0: TempTurnParameter = 50; SyncTurnParameter = 50 × 100 / 100 × 2
                    // = 100 (SyncData was reset by dOutputEnableRegulation); SyncTachoDif = 100; P = 100 × 3,
                    // I = 100 × 1, D = (100 − 0) × 1; correction (300 + 100 + 100) / 4 = 125. A: 50 − 125 =
                    // −75, turning with target 50: within ±50, so −50. B: 50 + 125 → 100 → 50.
    assert_eq!(speeds(&vm), [-50, 50]);
    assert_eq!(vm.io.applied_power(0), Some(-50), "the correction drives A");
    vm.run_ms(100); // t = 560, after U + 504
                    // SyncTurnParameter 200, SyncTachoDif 200: correction (600 + 300 + 100) / 4 = 250: the
                    // same limits, −50 and 50.
    assert_eq!(speeds(&vm), [-50, 50]);
}

/// synclimit.nxc on moving motors (the headless world's first-order motors): a synchronised
/// pair ends its movement together, however far the other motor's own limit is.
#[test]
fn a_synchronised_pair_stops_together_as_d_output_c() {
    let (_, v) = run_to_end("synclimit", 5000);
    assert_eq!(v.len(), 11, "{v:?}");
    // c_output.c cOutputUpdateIomap copies MotorRunState: RUNNING (0x20) once the flags are
    // taken.
    assert_eq!(v[0], 0x20, "A running");
    assert_eq!(v[1], 0x20, "B running");
    // d_output.c dOutputTachoLimitControl -> dOutputSyncTachoLimitControl, turn 0, SetSpeed
    // 50: when A's CurrentCaptureCount reaches its counts to run (180), both motors go IDLE in
    // the same pass, so B is idle as soon as A is ...
    assert_eq!(v[2], 0, "B idle when A is");
    assert!(v[3] >= 180, "A stopped at its limit: {}", v[3]);
    // ... far short of its own 720 (how far short depends on the motors, not the firmware).
    assert!(v[4] < 720, "B stopped with A: {}", v[4]);
    // dOutputSetSpeed RAMPDOWN (target 50, set 0): MOTOR_RUN_STATE_RAMPDOWN (0x40) for both.
    assert_eq!(v[5], 0x40, "A ramping down");
    assert_eq!(v[6], 0x40, "B ramping down");
    // dOutputRampDownFunction, synchronised without a turn: A at its counts to run calls
    // dOutputMotorReachedTachoLimit, which with REGSTATE_SYNCHRONE on A and B sets both motors'
    // SetSpeed, TargetSpeed and ActualSpeed to 0 and their run state IDLE.
    assert_eq!(v[7], 0, "B idle when A is");
    assert_eq!(v[8], 0, "A's ActualSpeed");
    assert_eq!(v[9], 0, "B's ActualSpeed");
    assert!(v[10] < 720, "B ramped down with A: {} counts", v[10]);
}

/// rampdown.nxc on a stalled motor: OnFwd(OUT_A, 50), then at 100 ms RAMPDOWN to 0 over a
/// 100-count limit, taken in frame U (101 to 103).
#[test]
fn a_stalled_ramp_down_gets_the_firmwares_help() {
    use nxtbal::vm::io::{out_field, Io};
    let program = Arc::new(Program::load(&fixture("rampdown")).unwrap());
    let mut world = HeadlessSettings::default();
    world.motor.no_load_speed_deg_s = 0.0;
    let mut vm = Vm::new(program, HeadlessIo::new(world), VmSettings::default());
    let speed = |vm: &Vm<HeadlessIo>| vm.io.output(0, out_field::ACTUAL_SPEED);
    vm.run_ms(130);
    // dOutputSetSpeed RAMPDOWN: SetSpeed 0; dOutputSetTachoLimit adds 100 to the counts to run
    // (the target speed 50 is positive). dOutputRampDownFunction: increment (100 − 0) / (50 −
    // 0 − MIN_MOVEMENT_POWER) = 2 counts per step down; unregulated, ActualSpeed = the target.
    assert_eq!(speed(&vm), 50);
    assert_eq!(vm.io.output(0, out_field::RUN_STATE), 0x40, "RAMPDOWN");
    // No count comes, so MotorRampDownCount passes 30 × 2 at U + 60: it restarts at 20 × 2 and
    // the target goes up by one; again 21 frames later.
    vm.run_ms(41); // t = 171: U + 68..70
    assert_eq!(speed(&vm), 51);
    vm.run_ms(21); // t = 192: U + 89..91
    assert_eq!(speed(&vm), 52);
    assert_eq!(vm.io.applied_power(0), Some(52), "the ramp's PWM drives A");
}

/// The lines of a virtual brick's out.txt after running a fixture for `seconds`.
fn run_on_virtual_brick(name: &str, seconds: f64) -> Vec<String> {
    let mut fw = nxtbal::virtual_brick::Firmware::from_config(&nxtbal::config::Config::seed());
    let file = format!("{name}.rxe");
    fw.flash_mut().put(&file, &fixture(name)).unwrap();
    let mut start = vec![0x80, 0x00];
    start.extend(file.as_bytes());
    start.resize(22, 0);
    fw.handle(&start);
    assert_eq!(fw.program(), Some(file.as_str()), "{:?}", fw.last_outcome());
    fw.advance_to(seconds);
    assert!(fw.program().is_none(), "{:?}", fw.last_outcome());
    let out = fw.flash().contents("out.txt").expect("out.txt was written");
    String::from_utf8(out.to_vec())
        .unwrap()
        .split("\r\n")
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect()
}

/// The expectations for tests/vm/syscalls.nxc's out.txt, each from the lego-1.29 firmware source
/// (dlech/nxt-firmware, AT91SAM7S256/Source), file and function named beside it.
fn check_syscalls(lines: &[String], world: &str) {
    let want: [(&str, &str); 75] = [
        // c_sound.c cSoundInit: State = SOUND_IDLE, Volume = SOUNDVOLUMESTEPS (d_sound.h, 4).
        ("0", "SoundState at start"),
        ("4", "SoundVolume at start"),
        // c_cmd.c cCmdWrapSoundPlayTone: NO_ERR; it only fills IOMAPSOUND and sets SOUND_UPDATE;
        // c_sound.c cSoundCtrl takes it in the next 1 ms frame (m_sched.c runs the modules
        // between the VM's slices), so right after the call State is still IDLE, Flags UPDATE.
        ("0", "PlayToneEx's result"),
        ("0", "SoundState before the sound module's frame"),
        (
            "1",
            "SoundFlags before the sound module's frame: SOUND_UPDATE",
        ),
        // ... Freq, Duration and Volume at c_sound.iom offsets 0, 2 and 29 (IOMapRead).
        ("440", "SoundFrequency"),
        ("500", "SoundDuration"),
        ("3", "SoundVolume after the tone"),
        // c_sound.c cSoundCtrl: SOUND_UPDATE with SOUND_TONE: State = SOUND_FREQ, and while
        // d_sound.c SoundReady is FALSE (SoundFreq: ready about 2 ms before the 500 ms end)
        // Flags |= SOUND_RUNNING.
        ("3", "SoundState 100 ms into the tone: SOUND_FREQ"),
        ("2", "SoundFlags 100 ms into the tone: SOUND_RUNNING"),
        // ... a new update restarts dSoundFreq with the new Freq.
        ("880", "SoundFrequency of the tone that replaced it"),
        ("3", "SoundState 100 ms into the new 200 ms tone"),
        // ... SoundReady: not looped, Flags &= ~SOUND_RUNNING, State = SOUND_IDLE.
        ("0", "SoundState after the new tone ended"),
        ("0", "SoundFlags after the new tone ended"),
        // c_cmd.c cCmdWrapSoundSetState returns the state it set (SOUND_STATE_STOP, 4);
        // cSoundCtrl case SOUND_STOP: State = SOUND_IDLE.
        ("4", "StopSound's result"),
        ("0", "SoundState after StopSound"),
        // c_cmd.c cCmdWrapSoundPlayFile: always NO_ERR; cSoundCtrl: FINDFIRST fails, so only
        // SOUND_UPDATE is cleared: nothing plays.
        ("0", "PlayFileEx of a missing file"),
        ("0", "SoundState after a missing file"),
        ("0", "SoundFlags after a missing file"),
        // c_cmd.c cCmdWrapIOMapRead: LOADER_ERR_BYTE of c_loader.c FINDFIRSTMODULE's
        // MODULENOTFOUND (modules.h 0x9000) as the SBYTE result.
        ("-112", "IOMapRead of an unknown module"),
        // c_loader.c IOMAPREAD: Offset + Count > IoMapSize (sizeof IOMAPSOUND, 30) is
        // OUTOFBOUNDERY (0x9100).
        ("-111", "IOMapRead past the sound map's end"),
        // c_cmd.c cCmdWrapIOMapRead: Count > MAX_IOM_BUFFER_SIZE (64) is ERR_INVALID_SIZE.
        ("-19", "IOMapRead of 65 bytes"),
        // c_loader.c IOMAPWRITE: the same bound on IOMAPUI (40 bytes, ForceOff at 39).
        ("-111", "IOMapWrite past the UI map's end"),
        // c_cmd.c cCmdInit: strncpy(FormatString, VM_FORMAT_STRING); c_cmd.iom IOMAPCMD.
        ("MindstormsNXT", "Command.mod FormatString"),
        // c_cmd.c cCmdCtrl: ProgStatus = PROG_RUNNING (2) when the program starts; cCmdInit:
        // Awake = TRUE (offsets 28, 29: IAR's one-byte enum).
        ("2", "Command.mod ProgStatus"),
        ("1", "Command.mod Awake"),
        // c_display.c cDisplayInit: Flags = DISPLAY_REFRESH | DISPLAY_ON (offset 117; BUSY
        // comes and goes with each refresh, so only the low bits are read).
        ("3", "DisplayFlags & 3"),
        // c_ui.c cUiCtrl INIT_STARTUP: SleepTimeout = PowerOffTimeSteps[PowerdownCode], a fresh
        // brick's PowerdownCode being POWER_OFF_TIME_DEFAULT (Functions.inl): 10 min. (A brick
        // whose owner changed the setting reads its own.)
        ("10", "SleepTimeout at start"),
        (
            "5",
            "SleepTimeout after SetSleepTimeout(5), an IOMapWrite of Ui.SleepTimeout",
        ),
        // c_cmd.c cCmdWrapKeepAlive: SleepTimeout * 60 * 1000.
        ("300000", "KeepAlive"),
        // c_cmd.c cCmdWrapSetSleepTimeout: value / 60000, 1 below a minute, 0 for 0.
        ("2", "SleepTimeout after SysSetSleepTimeout(150000)"),
        ("1", "SleepTimeout after SysSetSleepTimeout(30000)"),
        ("0", "SleepTimeout after SysSetSleepTimeout(0)"),
        // c_cmd.c cCmdBTCheckStatus: no connection's Name: ERR_COMM_CHAN_NOT_READY; a
        // connection >= SIZE_OF_BT_CONNECT_TABLE (4): ERR_INVALID_PORT.
        ("-32", "BluetoothStatus(0)"),
        ("-16", "BluetoothStatus(4)"),
        // c_cmd.c cCmdWrapCommBTWrite: c_comm.c cCommReq sets *pRetVal (CommStat) = INPROGRESS
        // before SENDDATA finds the connection unnamed, which changes only its return value:
        // STAT_COMM_PENDING; nothing completes the request, so CommStat stays INPROGRESS.
        ("32", "BluetoothWrite with no connection"),
        ("32", "BluetoothStatus(1) after it"),
        // c_cmd.c cCmdWrapCommBTConnection: cCommReq CONNECTBYNAME finds no device of the name
        // (a brick with nothing paired) and fails with BTCONNECTFAIL (0x9500): *pReturnVal is
        // its SBYTE, 0.
        ("0", "CommBTConnection to an unknown device"),
        // c_cmd.c cCmdColorSensorRead: a port whose type is not a colour one is
        // ERR_COMM_CHAN_NOT_READY; cCmdWrapColorSensorRead sized the arrays to NO_OF_COLORS.
        ("-32", "ColorSensorRead with no colour sensor"),
        ("4", "the raw array's length"),
        // c_cmd.c cCmdWrapReadSemData / cCmdWrapWriteSemData: gUsageSemData, 0 at start
        // (cCmdInit); OR in 5, clear 4.
        ("0", "ReadSemData at start"),
        ("5", "WriteSemData OR 5"),
        ("1", "WriteSemData clear 4"),
        ("1", "ReadSemData after"),
        // c_cmd.c cCmdComputeCalibratedValue: an unknown name is ERR_RC_ILLEGAL_VAL (-64,
        // stored through a UBYTE*: 192) and raw * 100 / 1023.
        ("192", "ComputeCalibValue of an unknown name"),
        ("50", "... its value, 512 * 100 / 1023"),
        // cCmdWrapUpdateCalibCacheInfo: SUCCESS; then (raw - min) * 100 / (max - min),
        // clamped to 100.
        ("0", "UpdateCalibCacheInfo"),
        ("0", "ComputeCalibValue of a cached name"),
        ("50", "... (200 - 100) * 100 / 200"),
        ("100", "... 400, clamped"),
        // c_cmd.c cCmdDatalogWrite: 3 bytes <= MAX_DATALOG_SIZE, an empty queue: NO_ERR.
        ("0", "DatalogWrite"),
        // c_loader.c RENAMEFILE: SUCCESS; the new name found: FILEEXISTS (0x8F00); the old
        // one missing: FILENOTFOUND (0x8700); open: d_loader.c dLoaderCheckFiles FILEISBUSY
        // (0x8B00); a 20-character name: d_loader.c dLoaderFind ILLEGALFILENAME (0x9200).
        ("0", "RenameFile"),
        ("36608", "RenameFile onto an existing name"),
        ("34560", "RenameFile of a missing file"),
        ("35584", "RenameFile of an open file"),
        ("37376", "RenameFile to a 20-character name"),
        // c_cmd.c cCmdWrapFileResolveHandle: the handle whose FileHandleTable entry has the
        // name, 'w' for CreateFile (cCmdWrapFileOpenWrite); else HANDLEALREADYCLOSED (0x8800)
        // and NOT_A_HANDLE (0xFF).
        ("0", "ResolveHandle of an open file"),
        ("1", "... the handle CreateFile gave"),
        ("1", "... writable"),
        ("34816", "ResolveHandle of a name not open"),
        ("255", "... NOT_A_HANDLE"),
        // c_cmd.c cCmdWrapListFiles: NO_ERR, one name per FINDFIRST/FINDNEXT match.
        ("0", "ListFiles"),
        ("1", "ListFiles' count"),
        ("b.txt", "ListFiles' name"),
        // c_loader.c IOMAPWRITE into IOMAPOUTPUT (c_output.iom: Flags 18, Mode 19, Speed 20,
        // RunState 25 of port A): SUCCESS; c_output.c cOutputCtrl takes the flags and
        // d_output.c gives ActualSpeed = the speed (as fw129.nxc's check); Speed reads back.
        ("0", "IOMapWrite into the output map"),
        ("50", "MotorActualSpeed after it"),
        ("50", "Output.mod Speed read back"),
        // c_input.iom INPUTSTRUCT: SensorType at offset 8; SENSOR_TYPE_TOUCH is 1.
        ("1", "Input.mod Type of port 1"),
        // c_cmd.c cCmdIOGetSet GETIN: RawValue (2) + port 8 * IO_IN_FPP (6) = 50 >=
        // IO_OUT_FIELD_COUNT (45): cCmdResolveIODataArg returns NULL, cCmdGetVal(NULL) 0.
        ("0", "SensorRaw of port 8"),
        // ... SETIN of the same: cCmdSetVal(NULL, ..) does nothing; the program carries on.
        ("1", "SetSensorType of port 8 carried on"),
        // GETOUT: 0x200 | (TachoCount (4) + 100 * IO_OUT_FPP (15)) = 0x7E0, module 3 >
        // MOD_OUTPUT: NULL, 0.
        ("0", "MotorTachoCount of port 100"),
        // c_sound.c cSoundCtrl: the file is found (FINDFIRST), its header is FILEFORMAT_SOUND
        // (modules.h 0x0100): State = SOUND_BUSY (2), Flags |= SOUND_RUNNING while its
        // buffers play; when the data runs out, SOUND_IDLE (100 ms of samples at 8000 Hz).
        ("0", "PlayFileEx of a sound file on the flash"),
        ("2", "SoundState 20 ms into it: SOUND_BUSY"),
        ("2", "SoundFlags 20 ms into it: SOUND_RUNNING"),
        ("0", "SoundState after it ended"),
    ];
    assert_lines(lines, &want, world);
}

#[test]
fn every_system_call_answers_as_the_firmware_headless() {
    check_syscalls(&run_golden(&fixture("syscalls")), "headless");
}

#[test]
fn every_system_call_answers_as_the_firmware_on_the_virtual_brick() {
    check_syscalls(&run_on_virtual_brick("syscalls", 3.0), "virtual brick");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn syscalls_compiled_by_nbc_give_the_firmware_values() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("syscalls.rxe");
    let status = std::process::Command::new("nbc")
        .arg("-sm-")
        .arg(format!("-O={}", out.display()))
        .arg(dir().join("syscalls.nxc"))
        .status()
        .expect("nbc runs");
    assert!(status.success(), "nbc compiles syscalls.nxc");
    check_syscalls(
        &run_golden(&std::fs::read(&out).unwrap()),
        "headless, fresh nbc",
    );
}

#[test]
fn vm_run_traces_every_system_call_on_stderr() {
    let out = tempfile::tempdir().unwrap();
    let output = nxtbal()
        .args(["vm", "run"])
        .arg(dir().join("fixtures/sound.rxe"))
        .args(["--duration", "1", "--trace-syscalls", "--out"])
        .arg(out.path())
        .assert()
        .success()
        .get_output()
        .clone();
    let err = String::from_utf8(output.stderr).unwrap();
    let calls: Vec<&str> = err.lines().filter(|l| l.starts_with("syscall ")).collect();
    // sound.nxc: CreateFile, then per value an IOMapWrite/IOMapRead or PlayFile and a
    // FileWrite, then CloseFile.
    assert_eq!(calls.len(), 13, "{err}");
    assert!(
        calls[0].contains("FileOpenWrite(status=0, handle=0, filename=\"out.txt\", length=256)")
            && calls[0].ends_with("-> status=0, handle=1"),
        "{}",
        calls[0]
    );
    assert!(
        calls[4].contains("SoundPlayFile(status=0, filename=\"! Startup.rso\", loop=0, volume=2)"),
        "{}",
        calls[4]
    );
    assert!(calls[12].contains("FileClose("), "{}", calls[12]);
    // Without the flag nothing is traced.
    let quiet = nxtbal()
        .args(["vm", "run"])
        .arg(dir().join("fixtures/sound.rxe"))
        .args(["--duration", "1", "--out"])
        .arg(out.path())
        .assert()
        .success()
        .get_output()
        .clone();
    assert!(!String::from_utf8(quiet.stderr)
        .unwrap()
        .contains("syscall "));
}

/// mailmap.nxc: mailbox messages live in Command.mod's memory pool as the firmware keeps them
/// (c_cmd.c cCmdMessageWrite, cCmdMessageGetSize, cCmdMessageRead, cCmdWrapMessageWrite,
/// cCmdWrapMessageRead), read back through IOMapRead of the pool's dope vectors.
#[test]
fn mailbox_messages_are_dope_vectors_in_the_pool() {
    let (_, v) = run_to_end("mailmap", 2000);
    let file = fixture("mailmap");
    let word = |at: usize| usize::from(u16::from_le_bytes([file[at], file[at + 1]]));
    // The file's DV count (its DV array's DV 0 Count), as in memmap's test.
    let (ds_count, static_size, dyn_defaults, dva_offset) =
        (word(16), word(20), word(24), word(32));
    let dv_count = word(38 + ds_count * 4 + dyn_defaults + dva_offset - static_size + 4) as i64;
    let primed = (dv_count / 2).min(200);
    let want: [(i64, &str); 36] = [
        // cCmdActivateProgram: cCmdGrowDopeVectorArray(min(Count / 2, 200)).
        (dv_count + primed, "DV 0's Count after activation"),
        (0, "SendMessage: NO_ERR"),
        // cCmdMessageWrite: an empty write slot, cCmdAllocDopeVector(.., 1) takes FreeHead, the
        // first of the DVs the activation primed (cCmdGrowDopeVectorArray links them in order).
        (dv_count, "the message's dope vector: the free list's head"),
        (1, "its ElemSize: 1"),
        // cCmdWrapMessageWrite: Length is the array's Count, the NUL with it.
        (4, "its Count: \"abc\" and the NUL"),
        (dv_count + 1, "the second message's dope vector"),
        // cCmdDVArrayAlloc of a never-allocated array: at PoolSize aligned to 4, right after
        // the 8-byte array allocated the same way just before.
        (8, "its Offset: 8 past the array allocated before it"),
        // cCmdAllocDopeVector: cCmdMemMgrInsertAtTail, after the array moved to the tail.
        (0, "its BackLink: that array's dope vector"),
        (0xFFFF, "its Link: NOT_A_DS_ID (the list's tail)"),
        (0, "DV 0's Count: the free list had room"),
        (0, "ReceiveMessage: NO_ERR"),
        (3 * 1000 + 97, "the oldest message read: \"abc\""),
        // cCmdMessageRead with Remove: cCmdFreeDopeVector resets the fields.
        (0xFFFF, "the read message's DV: Offset NOT_AN_OFFSET"),
        (0, "its ElemSize and Count: 0"),
        // cCmdFreeDopeVector pushes it on the free list's head; the next message takes it.
        (0, "the next message reuses the freed dope vector"),
        // A full queue: the write slot still holds the oldest; ReadIndex moves on (dropping it)
        // and its dope vector is reused, cCmdDVArrayAlloc with OldCount == NewCount.
        (0, "a sixth message into a full mailbox: NO_ERR"),
        (0, "it reuses the oldest message's dope vector"),
        (0, "in place"),
        (i64::from(b'2'), "the oldest was dropped: m2 first"),
        (i64::from(b'3'), "m3"),
        (i64::from(b'4'), "m4"),
        (i64::from(b'5'), "m5"),
        (i64::from(b'6'), "m6"),
        // cCmdMessageGetSize: no message, STAT_MSG_EMPTY_MAILBOX; cCmdWrapMessageRead leaves
        // the destination one NUL.
        (64, "an empty mailbox: STAT_MSG_EMPTY_MAILBOX"),
        (0, "and an empty string"),
        // QueueID >= MESSAGE_QUEUE_COUNT (20): ERR_INVALID_QUEUE, both ways.
        (-18, "SendMessage to mailbox 20: ERR_INVALID_QUEUE"),
        (-18, "ReceiveMessage from mailbox 20: ERR_INVALID_QUEUE"),
        // Length > MAX_MESSAGE_SIZE (59, the NUL counted): ERR_INVALID_SIZE.
        (-19, "60 bytes: ERR_INVALID_SIZE"),
        (0, "59 bytes: NO_ERR"),
        // A 0-byte message is stored (cCmdDVArrayAlloc to 0 does nothing); cCmdWrapMessageRead
        // reads only a message of MessageSize > 0, so it answers NO_ERR with an empty string
        // and leaves it: it stays at the head, and the message after it is never reached.
        (0, "a message of no bytes: NO_ERR"),
        (0, "read: NO_ERR, empty"),
        (0, "read again: it is still there"),
        (0, "a message after it is not reached"),
        // cCmdDatalogWrite: the same allocation (cCmdAllocDopeVector(.., 1), then
        // cCmdDVArrayAlloc to the array's Count) into the datalog queue.
        (0, "DatalogWrite: NO_ERR"),
        (
            1,
            "its dope vector is one the activation primed, not the file's",
        ),
        (1005, "ElemSize 1, Count 5"),
    ];
    assert_eq!(v.len(), want.len(), "{v:?}");
    for (i, (value, what)) in want.iter().enumerate() {
        assert_eq!(v[i], *value, "line {}: {what}", i + 1);
    }
}
