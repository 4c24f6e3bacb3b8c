//! The hexapod trainer's A3C worker: one leg (or the centralized agent) with its replay
//! pool, computing the gradient of one contiguous window of a pooled episode through the
//! LSTM (truncated BPTT from the state recorded while acting). The trainer
//! ([`super::hexapod::HexapodTrainer`]) owns one per leg and runs them with
//! [`super::a3c::run_workers`]; this module knows nothing of the robot or the schedule.

use super::a3c::{UpdateStats, Worker};
use super::config::LossConfig;
use super::pool::Pool;
use crate::nn::loss::{a3c_loss, gae, A3cCoefs, A3cTargets};
use crate::nn::{
    LstmState, RecurrentConfig, RecurrentNet, RecurrentOutput, RecurrentWorkspace, SplitMix64,
};

/// One leg's (or the centralized agent's) A3C worker.
#[derive(Debug)]
pub struct SequenceWorker {
    net: RecurrentNet,
    ws: RecurrentWorkspace,
    /// The replay pool.
    pub pool: Pool,
    /// Sampling RNG.
    pub rng: SplitMix64,
    seq: usize,
    loss: LossConfig,
    buf: Buffers,
}

/// The worker's per-window buffers, kept between gradients so they are allocated once.
#[derive(Debug, Default)]
struct Buffers {
    x: Vec<f32>,
    d_policy: Vec<f32>,
    d_value: Vec<f32>,
    d_aux: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    aux_w: Vec<f32>,
}

impl SequenceWorker {
    /// A worker with a local copy of `net`, training on `seq`-tick windows of its pool.
    pub fn new(
        net: RecurrentNet,
        pool: Pool,
        rng: SplitMix64,
        seq: usize,
        loss: LossConfig,
    ) -> Self {
        let ws = net.workspace(seq + 1);
        Self {
            net,
            ws,
            pool,
            rng,
            seq,
            loss,
            buf: Buffers::default(),
        }
    }

    /// The shape of its network (the trainer rebuilds pooled episodes from it on resume).
    pub(crate) fn config(&self) -> &RecurrentConfig {
        self.net.config()
    }
}

impl Worker for SequenceWorker {
    fn param_count(&self) -> usize {
        self.net.params.len()
    }
    fn set_params(&mut self, p: &[f32]) {
        self.net.params.copy_from_slice(p);
    }
    fn compute(&mut self, grads: &mut [f32]) -> Option<UpdateStats> {
        // Disjoint borrows of the fields: the sample borrows the pool while the network,
        // its workspace and the buffers are written.
        let (net, ws, loss) = (&mut self.net, &mut self.ws, &self.loss);
        let Buffers {
            x,
            d_policy,
            d_value,
            d_aux,
            adv,
            ret,
            aux_w,
        } = &mut self.buf;
        let s = self.pool.sample(self.seq, &mut self.rng)?;
        let e = s.episode;
        let (len, no) = (s.len, e.obs_size);
        let cfg = net.config().clone();
        let (np, na) = (cfg.policy_outputs(), cfg.aux);
        // Inputs: the window plus the next observation, whose value is the bootstrap.
        x.clear();
        x.extend_from_slice(&e.obs[s.start * no..(s.start + len) * no]);
        x.extend_from_slice(s.next_obs());
        let (h, c) = s.init_state();
        let init = LstmState {
            h: h.to_vec(),
            c: c.to_vec(),
        };
        let out = net.forward(x, len + 1, &init, ws);
        let bootstrap = if s.ends_terminal() {
            0.0
        } else {
            out.value[len]
        };
        let values = &out.value[..len];
        let rewards = &e.rewards[s.start..s.start + len];
        adv.resize(len, 0.0);
        ret.resize(len, 0.0);
        gae(
            rewards,
            values,
            bootstrap,
            loss.gamma,
            loss.gae_lambda,
            adv,
            Some(ret),
        );
        for buf_len in [
            (&mut *d_policy, (len + 1) * np),
            (&mut *d_value, len + 1),
            (&mut *d_aux, (len + 1) * na),
        ] {
            buf_len.0.clear();
            buf_len.0.resize(buf_len.1, 0.0);
        }
        aux_w.clear();
        for _ in 0..len {
            aux_w.extend_from_slice(&e.aux_weights);
        }
        let view = RecurrentOutput {
            policy_logits: &out.policy_logits[..len * np],
            value: &out.value[..len],
            aux_logits: &out.aux_logits[..len * na],
        };
        let nh = cfg.policy_heads.len();
        let tg = A3cTargets {
            actions: &e.actions[s.start * nh..(s.start + len) * nh],
            advantages: adv,
            returns: ret,
            value_weights: Some(&e.value_weights[s.start..s.start + len]),
            aux_labels: &e.aux_labels[s.start * na..(s.start + len) * na],
            aux_weights: Some(aux_w),
        };
        let coefs = A3cCoefs {
            entropy: loss.entropy,
            value: loss.value,
            aux: loss.aux,
        };
        let l = a3c_loss(
            &cfg.policy_heads,
            &view,
            &tg,
            &coefs,
            d_policy,
            d_value,
            d_aux,
        );
        net.backward(ws, d_policy, d_value, d_aux, grads, None);
        Some(UpdateStats {
            total: l.total,
            policy: l.policy,
            entropy: l.entropy,
            value: l.value,
            aux: l.aux,
            samples: len,
        })
    }
}
