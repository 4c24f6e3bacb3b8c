//! Steps per second and real-time factor of the snake and the hexapod, in process and over the in-memory bus.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use ganglion_hil_sim::hexapod::*;
use ganglion_hil_sim::run::{run_hexapod_mem, run_snake_mem, HexapodRun, SnakeRun};
use ganglion_hil_sim::snake::*;

fn snake(c: &mut Criterion) {
    let params = SnakeParams::default();
    let gait = Serpenoid::default();
    let pegs = PegArray::generate(&PegArrayParams::default(), 1);
    let mut g = c.benchmark_group("snake");
    g.throughput(Throughput::Elements(1));
    let mut w = SnakeWorld::new(params, pegs, gait.pose(0.0, [0.0, 0.0], 0.0), 1);
    let cmds: Vec<_> = (0..178)
        .map(|k| gait.commands((k + 1) as f64 * params.dt))
        .collect();
    let mut k = 0;
    g.bench_function("in_process_tick", |b| {
        b.iter(|| {
            w.step_with(&cmds[k % 178]);
            k += 1;
        })
    });
    let spec = SnakeRun {
        seconds: 100.0 * params.dt,
        ..SnakeRun::default()
    };
    g.throughput(Throughput::Elements(100));
    g.bench_function("mem_bus_100_ticks", |b| {
        b.iter(|| run_snake_mem(&spec, &mut std::io::sink()).unwrap())
    });
    g.finish();
    println!(
        "control tick = {:.4} s: real-time factor = {:.4} s / (time per tick)",
        params.dt, params.dt
    );
    let ticks = 2000u64;
    let spec = SnakeRun {
        seconds: ticks as f64 * params.dt,
        ..SnakeRun::default()
    };
    let mut k = 0;
    cpu_figures(
        "snake",
        params.dt,
        ticks,
        &mut || {
            for _ in 0..ticks {
                w.step_with(&cmds[k % 178]);
                k += 1;
            }
        },
        &mut || {
            run_snake_mem(&spec, &mut std::io::sink()).unwrap();
        },
    );
}

/// CPU time per tick of `ticks` ticks in process and over the bus, and the real-time factor
/// on one core.
fn cpu_figures<'a>(
    name: &str,
    dt: f64,
    ticks: u64,
    in_process: &'a mut dyn FnMut(),
    over_bus: &'a mut dyn FnMut(),
) {
    for (how, run) in [("in process", in_process), ("over MemBus", over_bus)] {
        let (c0, t0) = (thread_cpu_ns(), std::time::Instant::now());
        run();
        let wall = t0.elapsed().as_secs_f64() / ticks as f64;
        if let (Some(c0), Some(c1)) = (c0, thread_cpu_ns()) {
            let cpu = (c1 - c0) as f64 * 1e-9 / ticks as f64;
            println!(
                "{name} {how}: {:.1} us CPU per tick ({:.1}x real time on one core), {:.1} us wall",
                cpu * 1e6,
                dt / cpu,
                wall * 1e6
            );
        }
    }
    if let Ok(l) = std::fs::read_to_string("/proc/loadavg") {
        println!("load average at measurement: {}", l.trim());
    }
}

/// CPU time this thread has run, ns (Linux `/proc/thread-self/schedstat`, first field), so
/// that the figure printed below is one core's cost even on a loaded machine.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn hexapod(c: &mut Criterion) {
    let params = HexapodParams::default();
    let q = default_stance(&params.desc);
    let mut w = HexapodWorld::new(params, q, 0.5, 0.0, 1);
    w.drop_to(0.0);
    w.hold(&q, 30.0, 0.5);
    let mut g = c.benchmark_group("hexapod");
    g.sample_size(20);
    g.throughput(Throughput::Elements(1));
    g.bench_function("in_process_tick", |b| b.iter(|| w.step()));
    let spec = HexapodRun {
        seconds: 20.0 * params.dt as f64,
        ..HexapodRun::default()
    };
    g.throughput(Throughput::Elements(20));
    g.bench_function("mem_bus_20_ticks", |b| {
        b.iter(|| run_hexapod_mem(&spec, &mut std::io::sink()).unwrap())
    });
    g.finish();
    // Wall time above counts the other processes sharing the cores; CPU time does not.
    let ticks = 2000;
    let spec = HexapodRun {
        seconds: ticks as f64 * params.dt as f64,
        ..HexapodRun::default()
    };
    cpu_figures(
        "hexapod",
        params.dt as f64,
        ticks,
        &mut || {
            for _ in 0..ticks {
                w.step();
            }
        },
        &mut || {
            run_hexapod_mem(&spec, &mut std::io::sink()).unwrap();
        },
    );
}

criterion_group!(benches, snake, hexapod);
criterion_main!(benches);
