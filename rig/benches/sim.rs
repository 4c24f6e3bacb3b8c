//! Steps per second and real-time factor of the snake and the hexapod, in process and over the in-memory bus.
//!
//! Every timed region steps a world that was built (and, for the hexapod, dropped and
//! settled) before timing began, in process and over the bus alike, so the two figures
//! differ by the bus only, not by world construction.
// `criterion_group!` defines an undocumented `pub fn`.
#![allow(missing_docs)]
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use ganglion_bus::mem::{BusConfig, MemBus, MemEndpoint};
use ganglion_hil_sim::hexapod::*;
use ganglion_hil_sim::node::SimNodeConfig;
use ganglion_hil_sim::run::{Driver, HexapodRun, Logged, SnakeRun};
use ganglion_hil_sim::snake::*;
use ganglion_rig::run::{DriverNode, LockstepRun};

/// Ticks every world (in process and on the bus) runs after it is built and before any
/// timing, about 0.5 s simulated: the dropped hexapod lands (the training environment settles
/// for the same 25 ticks), and in process and on the bus alike no timed tick is a world's
/// first.
const WARM_UP: u64 = 25;

/// A lockstep run on the in-memory bus, built once, stepped tick by tick: the rig's
/// [`LockstepRun`] (driver frames, replies after the node's latency, the gate's tick, the CSV
/// row written to a sink as `ganglion sim` writes it to its log), without the construction
/// that `run_snake_mem` / `run_hexapod_mem` do on every call.
struct BusRun<R: Logged> {
    run: LockstepRun<MemEndpoint, DriverNode<MemEndpoint>, R>,
}

impl<R: Logged> BusRun<R> {
    fn new(world: R, driver: Driver, seed: u64) -> Self {
        let cfg = SimNodeConfig {
            seed,
            ..SimNodeConfig::default()
        };
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let run = LockstepRun::with_driver(
            &bus,
            bus.endpoint("sim"),
            bus.endpoint("driver"),
            world,
            driver,
            cfg,
        );
        BusRun { run }
    }

    /// The timed over-bus region ran `ticks` ticks of this run, which had been stepped
    /// before (`warm` ticks): not a freshly built world, and as many ticks as divided by.
    fn assert_warm_ticks(&self, warm: u32, ticks: u64) {
        assert!(warm > 0, "the over-bus world was not stepped before timing");
        assert_eq!(
            i64::from(self.run.node.ticks()) - i64::from(warm),
            ticks as i64,
            "the timed over-bus region did not step the warm world {ticks} times"
        );
    }

    fn tick(&mut self) {
        self.run.tick(&mut std::io::sink()).unwrap();
    }
}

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
    let spec = SnakeRun::default();
    let mut bus_run = BusRun::new(spec.world(), spec.driver(), spec.seed);
    let mut k = 0;
    for _ in 0..WARM_UP {
        w.step_with(&cmds[k % 178]);
        k += 1;
        bus_run.tick();
    }
    g.bench_function("in_process_tick", |b| {
        b.iter(|| {
            w.step_with(&cmds[k % 178]);
            k += 1;
        })
    });
    g.bench_function("mem_bus_tick", |b| b.iter(|| bus_run.tick()));
    g.finish();
    println!(
        "control tick = {:.4} s: real-time factor = {:.4} s / (time per tick)",
        params.dt, params.dt
    );
    let ticks = 2000u64;
    let warm = bus_run.run.node.ticks();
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
            for _ in 0..ticks {
                bus_run.tick();
            }
        },
    );
    bus_run.assert_warm_ticks(warm, ticks);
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
    let mut w = ganglion_hil_sim::world::standing_hexapod(params, 1);
    // The same robot on the bus: `HexapodRun::world` places it and holds the stance too.
    let spec = HexapodRun::default();
    let mut bus_run = BusRun::new(spec.world(), spec.driver(), spec.seed);
    for _ in 0..WARM_UP {
        w.step();
        bus_run.tick();
    }
    let mut g = c.benchmark_group("hexapod");
    g.sample_size(20);
    g.throughput(Throughput::Elements(1));
    g.bench_function("in_process_tick", |b| b.iter(|| w.step()));
    g.bench_function("mem_bus_tick", |b| b.iter(|| bus_run.tick()));
    g.finish();
    // Wall time above counts the other processes sharing the cores; CPU time does not.
    let ticks = 2000;
    let warm = bus_run.run.node.ticks();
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
            for _ in 0..ticks {
                bus_run.tick();
            }
        },
    );
    bus_run.assert_warm_ticks(warm, ticks);
}

criterion_group!(benches, snake, hexapod);
criterion_main!(benches);
