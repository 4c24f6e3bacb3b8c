//! Segmentation + reassembly throughput (MB/s of payload) for classic and FD frames, and
//! in-memory bus throughput (frames/s of simulation).
// `criterion_group!` defines an undocumented `pub fn`.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use ganglion_bus::mem::{BusConfig, MemBus};
use ganglion_protocol::frame::{CanBus, Frame, Id};
use ganglion_protocol::transfer::{FrameKind, Reassembler, Segmenter};
use std::hint::black_box;
use std::time::Duration;

fn payload(n: usize) -> Vec<u8> {
    (0..n)
        .map(|i| (i as u32).wrapping_mul(2_654_435_761).rotate_left(7) as u8)
        .collect()
}

fn transfer(c: &mut Criterion) {
    let mut g = c.benchmark_group("segment+reassemble");
    for (name, kind) in [
        ("classic", FrameKind::Classic),
        ("fd", FrameKind::Fd { brs: true }),
    ] {
        for n in [64usize, 1007, 4096] {
            let p = payload(n);
            g.throughput(Throughput::Bytes(n as u64));
            g.bench_with_input(BenchmarkId::new(name, n), &p, |b, p| {
                let mut r: Reassembler<4096, 2> = Reassembler::new();
                let mut tid = 0u8;
                b.iter(|| {
                    tid = (tid + 1) & 31;
                    let mut len = 0;
                    for f in Segmenter::new(Id::Standard(0x700), kind, tid, black_box(p)) {
                        if let Ok(Some(t)) = r.push(&f) {
                            len = t.payload.len();
                        }
                    }
                    assert_eq!(len, p.len());
                });
            });
        }
        let p = payload(4096);
        g.throughput(Throughput::Bytes(4096));
        g.bench_with_input(
            BenchmarkId::new(format!("{name}-segment-only"), 4096),
            &p,
            |b, p| {
                b.iter(|| Segmenter::new(Id::Standard(0x700), kind, 1, black_box(p)).count());
            },
        );
    }
    g.finish();
}

fn bus(c: &mut Criterion) {
    let mut g = c.benchmark_group("membus");
    for (name, cfg, fd) in [
        ("classic", BusConfig::CLASSIC_1M, false),
        ("fd", BusConfig::FD_1M_5M, true),
    ] {
        const N: usize = 1000;
        g.throughput(Throughput::Elements(N as u64));
        g.bench_function(BenchmarkId::new("frames", name), |b| {
            let frame = if fd {
                Frame::new_fd(Id::Standard(0x700), &payload(64), true).unwrap()
            } else {
                Frame::new(Id::Standard(0x700), &payload(8)).unwrap()
            };
            b.iter(|| {
                let bus = MemBus::new(cfg);
                let mut a = bus.endpoint("a");
                let mut z = bus.endpoint("z");
                let _c = bus.endpoint("c");
                let mut got = 0;
                for i in 0..N {
                    a.try_send(bus.now_ns(), &frame).unwrap();
                    if i % 32 == 31 {
                        bus.run_until_idle();
                        while z.try_recv(bus.now_ns()).unwrap().is_some() {
                            got += 1;
                        }
                    }
                }
                bus.run_until_idle();
                while z.try_recv(bus.now_ns()).unwrap().is_some() {
                    got += 1;
                }
                assert_eq!(got, N);
            });
        });
    }
    g.finish();
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .sample_size(20)
}

criterion_group! { name = benches; config = config(); targets = transfer, bus }
criterion_main!(benches);
