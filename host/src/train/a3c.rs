//! The A3C core, generic over the network and the environment: one shared global network
//! with its optimizer, and workers (one thread per body part) that compute gradients on a
//! local copy, push them into the global network and pull its weights back.
//!
//! The global network is a flat `f32` parameter vector ([`crate::nn::Layout`] names its
//! tensors) behind a mutex, with the optimizer ([`crate::nn::Adam`], Nadam by flag) and
//! global-norm clipping applied at push time, as in the authors' TensorFlow code
//! (`apply_gradients` of the local gradients onto the global variables).
//!
//! Two schedules ([`Schedule`]):
//! - `Async`: every worker pushes as soon as its gradient is ready (the paper's A3C). The
//!   order of pushes depends on thread timing, so runs are not repeatable.
//! - `Deterministic`: the same threads, but push number `u` of worker `k` waits for the
//!   global turn `u · W + k` (round robin). Gradients are still computed in parallel;
//!   only the pushes are ordered, and each worker pulls right after its own push, so which
//!   weights every gradient is computed on is fixed: a seeded run is bit-for-bit repeatable.
//!
//! A non-finite loss, gradient or resulting weight never reaches the global network: the
//! push is skipped and logged, and if a step ever produced non-finite weights they are
//! restored from the last good snapshot ([`Global::mark_good`]).

use std::sync::{Condvar, Mutex, MutexGuard};

use serde::{Deserialize, Serialize};

use super::checkpoint::TensorMismatch;
use super::config::{OptimizerConfig, OptimizerKind};
use crate::nn::{clip_global_norm, Adam, Layout};

/// Push schedule of the workers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Schedule {
    /// Push whenever ready (asynchronous A3C).
    Async,
    /// Round-robin push order (repeatable).
    Deterministic,
}

/// The loss terms of one gradient (sums over the samples of the update).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// policy − β entropy + c_v value + c_a aux.
    pub total: f64,
    /// Σ −A log π.
    pub policy: f64,
    /// Σ H.
    pub entropy: f64,
    /// Σ w (R − V)².
    pub value: f64,
    /// Σ w BCE.
    pub aux: f64,
    /// Samples (ticks) in the update.
    pub samples: usize,
}

impl UpdateStats {
    fn add(&mut self, o: &UpdateStats) {
        self.total += o.total;
        self.policy += o.policy;
        self.entropy += o.entropy;
        self.value += o.value;
        self.aux += o.aux;
        self.samples += o.samples;
    }
    /// Whether every loss term is finite.
    pub fn is_finite(&self) -> bool {
        [self.total, self.policy, self.entropy, self.value, self.aux]
            .iter()
            .all(|v| v.is_finite())
    }
}

/// What a push did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PushOutcome {
    /// Applied; the gradient's global norm before clipping.
    Applied {
        /// Norm before clipping.
        norm: f64,
    },
    /// Skipped: the loss or the gradient was not finite.
    SkippedNonFinite,
    /// Applied, but the weights became non-finite and were restored from the last good
    /// snapshot.
    Restored,
}

/// The optimizer state saved in checkpoints.
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizerState {
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
    /// Steps taken.
    pub t: u64,
}

/// The inside of the global network (under its mutex).
#[derive(Clone, Debug)]
pub(crate) struct GlobalState {
    /// Flat weights.
    pub params: Vec<f32>,
    /// Optimizer.
    pub opt: Adam<f32>,
    /// Pushes applied since the start of training.
    pub updates: u64,
    /// Pushes skipped (non-finite) since the start of training.
    pub skipped: u64,
    /// Weight restores since the start of training.
    pub restores: u64,
    /// Deterministic schedule: the next turn.
    turn: u64,
    last_good: Option<(Vec<f32>, Adam<f32>)>,
}

/// The shared global network: weights, optimizer, counters.
#[derive(Debug)]
pub struct Global {
    state: Mutex<GlobalState>,
    turn_cv: Condvar,
    layout: Layout,
    clip_norm: f64,
}

fn make_opt(n: usize, cfg: &OptimizerConfig) -> Adam<f32> {
    let mut o = match cfg.kind {
        OptimizerKind::Adam => Adam::new(n, cfg.lr),
        OptimizerKind::Nadam => Adam::nadam(n, cfg.lr),
    };
    o.beta1 = cfg.beta1 as f32;
    o.beta2 = cfg.beta2 as f32;
    o.eps = cfg.eps as f32;
    o
}

impl Global {
    /// A global network with initial weights `params` (laid out by `layout`).
    pub fn new(params: Vec<f32>, layout: Layout, cfg: &OptimizerConfig) -> Self {
        assert_eq!(
            params.len(),
            layout.len(),
            "parameters do not match the layout"
        );
        let opt = make_opt(params.len(), cfg);
        let st = GlobalState {
            params,
            opt,
            updates: 0,
            skipped: 0,
            restores: 0,
            turn: 0,
            last_good: None,
        };
        let g = Self {
            state: Mutex::new(st),
            turn_cv: Condvar::new(),
            layout,
            clip_norm: cfg.clip_norm,
        };
        g.mark_good();
        g
    }

    fn lock(&self) -> MutexGuard<'_, GlobalState> {
        // A worker that panicked while holding the lock leaves consistent data (every
        // mutation below completes or is rolled back before any panic point), so recover.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Names and shapes of the weights.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Copies the current weights into `out`.
    pub fn pull(&self, out: &mut [f32]) {
        out.copy_from_slice(&self.lock().params);
    }

    /// A copy of the current weights.
    pub fn params(&self) -> Vec<f32> {
        self.lock().params.clone()
    }

    /// (updates applied, pushes skipped, restores).
    pub fn counters(&self) -> (u64, u64, u64) {
        let s = self.lock();
        (s.updates, s.skipped, s.restores)
    }

    /// Pushes one gradient (clipped in place), as one optimizer step on the global weights.
    /// `loss_finite` = whether the worker's loss was finite.
    pub fn push(&self, grads: &mut [f32], loss_finite: bool) -> PushOutcome {
        let mut st = self.lock();
        Self::push_locked(&mut st, grads, loss_finite, self.clip_norm)
    }

    fn push_locked(
        st: &mut GlobalState,
        grads: &mut [f32],
        loss_finite: bool,
        clip: f64,
    ) -> PushOutcome {
        let norm = if clip > 0.0 {
            clip_global_norm(&mut [grads], clip)
        } else {
            crate::nn::global_norm(grads)
        };
        if !loss_finite || !norm.is_finite() {
            st.skipped += 1;
            eprintln!(
                "a3c: non-finite loss or gradient (norm {norm}); update {} skipped",
                st.updates
            );
            return PushOutcome::SkippedNonFinite;
        }
        let GlobalState { params, opt, .. } = st;
        opt.step(params, grads);
        if params.iter().all(|p| p.is_finite()) {
            st.updates += 1;
            PushOutcome::Applied { norm }
        } else {
            st.restores += 1;
            st.skipped += 1;
            if let Some((p, o)) = &st.last_good {
                st.params.clone_from(p);
                st.opt = o.clone();
            }
            eprintln!("a3c: non-finite weights after an update; last good weights reloaded");
            PushOutcome::Restored
        }
    }

    /// Records the current weights and optimizer as the last good state (restored if a
    /// later update produces non-finite weights). Called after every round.
    pub fn mark_good(&self) {
        let mut st = self.lock();
        if st.params.iter().all(|p| p.is_finite()) {
            st.last_good = Some((st.params.clone(), st.opt.clone()));
        }
    }

    /// The optimizer state (for checkpoints).
    pub fn optimizer_state(&self) -> OptimizerState {
        let st = self.lock();
        OptimizerState {
            m: st.opt.m.clone(),
            v: st.opt.v.clone(),
            t: st.opt.t,
        }
    }

    /// Restores weights, optimizer state and counters (from a checkpoint).
    pub fn restore(
        &self,
        params: &[f32],
        opt: &OptimizerState,
        counters: (u64, u64, u64),
    ) -> Result<(), TensorMismatch> {
        let mut st = self.lock();
        let n = st.params.len();
        if let Some(&have) = [params.len(), opt.m.len(), opt.v.len()]
            .iter()
            .find(|&&l| l != n)
        {
            return Err(TensorMismatch::Size { have, want: n });
        }
        st.params.copy_from_slice(params);
        st.opt.m.copy_from_slice(&opt.m);
        st.opt.v.copy_from_slice(&opt.v);
        st.opt.t = opt.t;
        (st.updates, st.skipped, st.restores) = counters;
        drop(st);
        self.mark_good();
        Ok(())
    }

    fn wait_turn(&self, turn: u64) -> MutexGuard<'_, GlobalState> {
        let mut st = self.lock();
        while st.turn != turn {
            st = self.turn_cv.wait(st).unwrap_or_else(|e| e.into_inner());
        }
        st
    }
}

/// One A3C worker (one body part): owns its local network, its data and its RNG.
pub(crate) trait Worker: Send {
    /// Number of parameters of its network (must equal the global network's).
    fn param_count(&self) -> usize;
    /// Sets the local copy's weights (a pull).
    fn set_params(&mut self, params: &[f32]);
    /// Computes one gradient on the local copy, ADDING it into `grads` (zeroed by the
    /// caller). Returns `None` when the worker has nothing to learn from yet.
    fn compute(&mut self, grads: &mut [f32]) -> Option<UpdateStats>;
}

/// What one worker did in a round.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct WorkerReport {
    /// Sum of the loss terms of its applied pushes.
    pub stats: UpdateStats,
    /// Pushes applied.
    pub applied: usize,
    /// Pushes skipped (non-finite, or restored).
    pub skipped: usize,
    /// Largest gradient norm before clipping.
    pub max_norm: f64,
}

/// Where one worker's pushes go in the round.
#[derive(Clone, Copy)]
struct Slot {
    k: usize,
    nw: usize,
    updates: usize,
    sched: Schedule,
    base: u64,
}

fn run_one<W: Worker>(global: &Global, w: &mut W, start: &[f32], slot: Slot) -> WorkerReport {
    let Slot {
        k,
        nw,
        updates,
        sched,
        base,
    } = slot;
    crate::nn::enable_flush_to_zero();
    let mut rep = WorkerReport::default();
    // The weights at the start of the round (taken before any thread ran: a thread that
    // starts late must not see another worker's first push).
    let mut local = start.to_vec();
    let mut grads = vec![0.0f32; w.param_count()];
    w.set_params(&local);
    for u in 0..updates {
        grads.iter_mut().for_each(|g| *g = 0.0);
        let stats = w.compute(&mut grads);
        let mut st = match sched {
            Schedule::Async => global.lock(),
            Schedule::Deterministic => global.wait_turn(base + (u * nw + k) as u64),
        };
        if let Some(s) = stats {
            match Global::push_locked(&mut st, &mut grads, s.is_finite(), global.clip_norm) {
                PushOutcome::Applied { norm } => {
                    rep.applied += 1;
                    rep.stats.add(&s);
                    rep.max_norm = rep.max_norm.max(norm);
                }
                PushOutcome::SkippedNonFinite | PushOutcome::Restored => rep.skipped += 1,
            }
        }
        // Pull right after the own push (and, after a skip, this reloads good weights into
        // the local copy, whatever the worker's copy had become).
        local.copy_from_slice(&st.params);
        if sched == Schedule::Deterministic {
            st.turn += 1;
            drop(st);
            global.turn_cv.notify_all();
        } else {
            drop(st);
        }
        w.set_params(&local);
    }
    rep
}

/// Runs every worker on its own thread for `updates` pushes each and waits for all of them.
/// Returns one report per worker, in worker order.
pub(crate) fn run_workers<W: Worker>(
    global: &Global,
    workers: &mut [W],
    updates: usize,
    sched: Schedule,
) -> Vec<WorkerReport> {
    let nw = workers.len();
    let base = {
        let mut st = global.lock();
        st.turn = 0;
        st.turn
    };
    let start = global.params();
    let start = &start[..];
    let reports = std::thread::scope(|s| {
        let handles: Vec<_> = workers
            .iter_mut()
            .enumerate()
            .map(|(k, w)| {
                s.spawn(move || {
                    run_one(
                        global,
                        w,
                        start,
                        Slot {
                            k,
                            nw,
                            updates,
                            sched,
                            base,
                        },
                    )
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect::<Vec<_>>()
    });
    global.mark_good();
    reports
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::Layout;

    /// A worker with a quadratic loss ½ |θ − target|², optionally injecting a NaN.
    struct Quad {
        theta: Vec<f32>,
        target: f32,
        nan_at: Option<usize>,
        calls: usize,
    }

    impl Worker for Quad {
        fn param_count(&self) -> usize {
            self.theta.len()
        }
        fn set_params(&mut self, p: &[f32]) {
            self.theta.copy_from_slice(p);
        }
        fn compute(&mut self, g: &mut [f32]) -> Option<UpdateStats> {
            let mut l = 0.0;
            for (gi, &t) in g.iter_mut().zip(&self.theta) {
                *gi += t - self.target;
                l += 0.5 * ((t - self.target) as f64).powi(2);
            }
            if self.nan_at == Some(self.calls) {
                g[0] = f32::NAN;
                l = f64::NAN;
            }
            self.calls += 1;
            Some(UpdateStats {
                total: l,
                samples: 1,
                ..Default::default()
            })
        }
    }

    fn layout(n: usize) -> Layout {
        let mut l = Layout::new();
        l.push("w", &[n]);
        l
    }

    fn cfg() -> OptimizerConfig {
        OptimizerConfig {
            kind: OptimizerKind::Adam,
            lr: 0.05,
            clip_norm: 40.0,
            ..Default::default()
        }
    }

    fn workers(nan_at: Option<usize>) -> Vec<Quad> {
        (0..4)
            .map(|k| Quad {
                theta: vec![0.0; 8],
                target: k as f32,
                nan_at: if k == 2 { nan_at } else { None },
                calls: 0,
            })
            .collect()
    }

    #[test]
    fn deterministic_schedule_is_repeatable_and_learns() {
        let run = || {
            let g = Global::new(vec![0.0; 8], layout(8), &cfg());
            let mut ws = workers(None);
            for _ in 0..5 {
                run_workers(&g, &mut ws, 20, Schedule::Deterministic);
            }
            g.params()
        };
        let a = run();
        let b = run();
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        // The workers' targets are 0..3: the shared weights settle near their mean 1.5.
        assert!(a.iter().all(|&v| (v - 1.5).abs() < 0.3), "{a:?}");
    }

    #[test]
    fn async_schedule_learns() {
        let g = Global::new(vec![0.0; 8], layout(8), &cfg());
        let mut ws = workers(None);
        for _ in 0..5 {
            run_workers(&g, &mut ws, 20, Schedule::Async);
        }
        assert_eq!(g.counters().0, 400);
        // Thread timing decides the push order, so only ask for the neighbourhood of 1.5.
        assert!(
            g.params().iter().all(|&v| (v - 1.5).abs() < 0.75),
            "{:?}",
            g.params()
        );
    }

    #[test]
    fn injected_nan_skips_the_update_and_keeps_weights_finite() {
        let g = Global::new(vec![0.0; 8], layout(8), &cfg());
        let mut ws = workers(Some(3));
        let reps = run_workers(&g, &mut ws, 10, Schedule::Deterministic);
        assert_eq!(reps[2].skipped, 1);
        assert_eq!(reps[2].applied, 9);
        assert_eq!(g.counters(), (39, 1, 0));
        assert!(g.params().iter().all(|v| v.is_finite()));
        // The run with the NaN equals a run where worker 2 simply skipped that push.
        assert!(ws[2].theta.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn non_finite_weights_are_restored_from_the_last_good_state() {
        let g = Global::new(
            vec![1.0; 4],
            layout(4),
            &OptimizerConfig {
                clip_norm: 0.0,
                ..cfg()
            },
        );
        let before = g.params();
        // A finite but huge gradient with a huge learning rate overflows the weights.
        {
            let mut st = g.lock();
            st.opt.lr = f32::MAX;
        }
        let mut grads = vec![1e30f32; 4];
        assert_eq!(g.push(&mut grads, true), PushOutcome::Restored);
        assert_eq!(g.params(), before);
        assert_eq!(g.counters(), (0, 1, 1));
    }
}
