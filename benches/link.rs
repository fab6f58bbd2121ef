//! Direct-command round trips (GET BATTERY LEVEL: request, firmware, reply, decode) per second,
//! on the in-process virtual brick and over loopback TCP to `nxtbal brick serve`'s server.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nxtbal::config::Config;
use nxtbal::nxt::brick::Brick;
use nxtbal::nxt::tcp::{TcpAddr, TcpTransport};
use nxtbal::virtual_brick::{server, Firmware, VirtualBrick};
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

fn benches(c: &mut Criterion) {
    let config = Config::seed();
    let mut g = c.benchmark_group("round_trip");
    g.throughput(Throughput::Elements(1));

    let mut brick = Brick::new(Box::new(VirtualBrick::new(&config.virtual_brick)));
    g.bench_function("in_process_battery", |b| {
        b.iter(|| brick.get_battery_level_mv().unwrap())
    });
    g.bench_function("in_process_output_state", |b| {
        b.iter(|| brick.get_output_state(0).unwrap())
    });

    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let firmware = Arc::new(Mutex::new(Firmware::new(&config.virtual_brick)));
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let serving =
        std::thread::spawn(move || server::serve(listener, firmware, st, |_| {}).unwrap());
    let addr = TcpAddr {
        host: "127.0.0.1".into(),
        port,
    };
    let mut brick = Brick::new(Box::new(
        TcpTransport::connect(&addr, Duration::from_secs(2)).unwrap(),
    ));
    g.bench_function("tcp_loopback_battery", |b| {
        b.iter(|| brick.get_battery_level_mv().unwrap())
    });
    g.finish();
    drop(brick);
    stop.store(true, Ordering::Relaxed);
    serving.join().unwrap();
}

criterion_group!(group, benches);
criterion_main!(group);
