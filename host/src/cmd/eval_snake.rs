//! `ganglion eval snake`: a learned policy (the firmware's fixed-point engine in SnakeGait's
//! learned loop, deployment options) against the compliant controller on the same seeded
//! peg arrays from identical starts; mean and variance of gait cycles per metre, the arrays
//! evaluated and stalled (a stall fails the comparison), and forward progress.

use crate::snake::eval::{evaluate, per_array_lines, plot, table, Controller, Scores};
use crate::snake::sim::{ActionChoice, SimSetting};
use anyhow::Context;
use clap::Args as ClapArgs;
use ganglion_firmware::nn::PolicyBank;
use ganglion_firmware::snake::AdmittanceGains;
use std::path::PathBuf;

/// Arguments of `ganglion eval snake`.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The learned policy blob.
    #[arg(long)]
    pub policy: PathBuf,
    /// More policies to evaluate on the same arrays, as NAME=FILE.gnw (e.g. the authors'
    /// actor from `policy import-paper`).
    #[arg(long = "also")]
    pub also: Vec<String>,
    /// Number of peg arrays.
    #[arg(long, default_value_t = 15)]
    pub arrays: usize,
    /// Seed of the peg arrays (and of the action sampling).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Simulated seconds per run.
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
    /// Take the most probable action instead of sampling (the robot sampled).
    #[arg(long)]
    pub greedy: bool,
    /// Compliant gains: code (the authors' K_A = 4) or paper (K_A = 5).
    #[arg(long, default_value = "code")]
    pub gains: String,
    /// Pegs per square metre (default: the simulator's calibrated arrays).
    #[arg(long)]
    pub peg_density: Option<f64>,
    /// Directory for per-run CSV logs (currentpos_x/y/z, β, actions), the table and the plot.
    #[arg(long, default_value = "runs/eval-snake")]
    pub out: PathBuf,
    /// Also write the per-array plot (SVG) here (it always goes to OUT/cycles.svg too).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Desired amplitude force τ_DA of the learned loop (default: the firmware's deployment
    /// value, 3.5; data collection uses 3.0). For diagnosis: τ_DA only shifts the policy's
    /// amplitude-force observation in the learned loop.
    #[arg(long)]
    pub learned_tau_d: Option<f32>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn load_bank(p: &std::path::Path) -> anyhow::Result<Box<PolicyBank>> {
    let blob = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
    let mut bank = Box::new(PolicyBank::new());
    bank.load_from(&blob)
        .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    Ok(bank)
}

/// Runs the evaluation and returns the scores (compliant first).
pub(crate) fn evaluate_all(a: &Args) -> anyhow::Result<Vec<Scores>> {
    let mut setting = SimSetting::default();
    if let Some(d) = a.peg_density {
        setting.pegs.density = d;
    }
    if let Some(t) = a.learned_tau_d {
        setting.learned_gait.tau_d_amp = t;
    }
    let gains = match a.gains.as_str() {
        "code" => AdmittanceGains::CODE,
        "paper" => AdmittanceGains::PAPER,
        g => anyhow::bail!("gains {g:?}: code or paper"),
    };
    std::fs::create_dir_all(&a.out)?;
    let mut policies = vec![("learned".to_string(), load_bank(&a.policy)?)];
    for s in &a.also {
        let (n, f) = s.split_once('=').context("--also NAME=FILE")?;
        policies.push((n.to_string(), load_bank(std::path::Path::new(f))?));
    }
    let bar = crate::train::progress_bar(
        (a.arrays * (1 + policies.len())) as u64,
        0,
        !a.quiet,
        "eval snake",
    );
    let tick = || bar.inc(1);
    let choice = if a.greedy {
        ActionChoice::Greedy
    } else {
        ActionChoice::Sample(a.seed ^ 0x5A4D)
    };
    let mut scores = vec![evaluate(
        &setting,
        "compliant",
        &Controller::Compliant(gains),
        a.seed,
        a.arrays,
        a.seconds,
        Some(&a.out),
        &tick,
    )?];
    for (n, b) in &policies {
        scores.push(evaluate(
            &setting,
            n,
            &Controller::Learned(b, choice),
            a.seed,
            a.arrays,
            a.seconds,
            Some(&a.out),
            &tick,
        )?);
    }
    bar.finish();
    Ok(scores)
}

/// What `ganglion eval snake` prints and writes to `table.md`: the table (arrays evaluated /
/// stalled, forward progress, the learned / compliant ratio or why the comparison fails),
/// then the per-array figures.
pub fn report(scores: &[Scores]) -> String {
    format!("{}\n{}", table(scores), per_array_lines(scores))
}

/// Runs `ganglion eval snake`.
pub fn run(a: Args) -> anyhow::Result<()> {
    let scores = evaluate_all(&a)?;
    let t = report(&scores);
    print!("{t}");
    std::fs::write(a.out.join("table.md"), &t)?;
    plot(&a.out.join("cycles.svg"), &scores)?;
    if let Some(p) = &a.plot {
        if let Some(d) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d)?;
        }
        plot(p, &scores)?;
        println!("plot: {}", p.display());
    }
    println!("logs, table.md and cycles.svg in {}", a.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_shows_stalls_and_forward_progress_of_every_controller() {
        let c = Scores {
            name: "compliant".into(),
            per_array: vec![3.0, 3.5],
            forward: vec![1.5, 1.2],
            cycles: 8.0,
        };
        let l = Scores {
            name: "learned".into(),
            per_array: vec![2.0, f64::INFINITY],
            forward: vec![2.0, 0.0],
            cycles: 8.0,
        };
        let r = report(&[c.clone(), l]);
        assert!(
            r.contains("| compliant | 3.250 | 0.062 | 2 / 0 | 1.350 |"),
            "{r}"
        );
        assert!(r.contains("| learned | inf | - | 2 / 1 | 1.000 |"), "{r}");
        assert!(
            r.contains("the comparison fails (stalled: learned 1 of 2"),
            "{r}"
        );
        assert!(r.contains("learned: 2.000 stall(inf)\n"), "{r}");
        assert!(r.contains("learned: 2.000 0.000\n"), "{r}");
        let ok = Scores {
            name: "learned".into(),
            per_array: vec![2.0, 2.5],
            forward: vec![2.0, 1.8],
            cycles: 8.0,
        };
        let r = report(&[c, ok]);
        assert!(r.contains("learned / compliant = 0.692"), "{r}");
    }
}
