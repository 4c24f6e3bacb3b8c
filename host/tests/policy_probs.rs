//! Must-show: `ganglion policy probs` (fixed point) against `--float` on the authors' actor,
//! over every window state of the ExperienceReplay logs, end to end through the command
//! functions (import-paper, then probs twice, then the CSVs compared).

use ganglion_host::snake::policy::{experience_replay_states, import_paper, probs, OBS_HEADER};
use ganglion_host::Chain;
use std::path::PathBuf;

/// The authors' trained actor, shipped in data/.
fn weights() -> PathBuf {
    ganglion_data::path("deep-sea-snake/converted/model-50000.weights.json")
        .unwrap_or_else(|e| panic!("{e}"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ganglion-policy-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn paper_actor_fixed_point_matches_float_on_experience_replay_states() {
    let blob = tmp("paper.gnw");
    import_paper(&weights(), &blob, &[], None, false).unwrap();
    assert!(blob.exists() && tmp("paper.gnw.float.json").exists());
    // Every window state of the 5 ExperienceReplay logs into one observation CSV.
    let files = ganglion_data::files("deep-sea-snake/converted", "ExperienceReplay_", ".csv")
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(files.len(), 5, "{files:?}");
    let mut csv = OBS_HEADER.join(",");
    csv.push('\n');
    let mut n = 0;
    for f in &files {
        for s in experience_replay_states(f).unwrap() {
            csv.push_str(
                &s.iter()
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join(","),
            );
            csv.push('\n');
            n += 1;
        }
    }
    let input = tmp("states.csv");
    std::fs::write(&input, csv).unwrap();
    let fixed = probs(&blob, &input, &tmp("fixed.csv"), false).unwrap();
    let float = probs(&blob, &input, &tmp("float.csv"), true).unwrap();
    // Read the written CSVs back (what a user gets).
    let read = |p: PathBuf| -> Vec<Vec<f64>> {
        let t = std::fs::read_to_string(p).unwrap();
        let mut l = t.lines();
        assert_eq!(l.next().unwrap(), "p0,p1,p2,p3,p4,p5,p6,p7,p8");
        l.map(|r| r.split(',').map(|v| v.parse().unwrap()).collect())
            .collect()
    };
    let (fc, fl) = (read(tmp("fixed.csv")), read(tmp("float.csv")));
    assert_eq!((fc.len(), fl.len()), (n, n));
    assert_eq!((fixed.len(), float.len()), (n, n));
    let argmax = |r: &Vec<f64>| {
        r.iter()
            .enumerate()
            .fold((0, f64::MIN), |b, (i, &p)| if p > b.1 { (i, p) } else { b })
            .0
    };
    let (mut agree, mut max_err) = (0usize, 0f64);
    for (a, b) in fc.iter().zip(&fl) {
        agree += usize::from(argmax(a) == argmax(b));
        for (x, y) in a.iter().zip(b) {
            max_err = max_err.max((x - y).abs());
        }
    }
    let rate = agree as f64 / n as f64;
    println!("policy probs on the authors' actor: {n} ExperienceReplay window states, argmax agreement {:.3} %, largest probability error {max_err:.5}", 100.0 * rate);
    assert_eq!(n, (768 + 522 + 880 + 340 + 691 - 5) * 6);
    assert!(rate >= 0.995, "argmax agreement {rate}");
    assert!(max_err <= 0.01, "largest probability error {max_err}");
}

#[test]
fn wrong_header_is_a_clear_error() {
    let blob = tmp("paper2.gnw");
    import_paper(&weights(), &blob, &[], None, true).unwrap();
    let bad = tmp("bad.csv");
    std::fs::write(
        &bad,
        "tau,amp,spfreq,tau_amp,tau_spf,amp_nom\n0,0,0,0,0,0\n",
    )
    .unwrap();
    let e = probs(&blob, &bad, &tmp("out.csv"), false).unwrap_err();
    let msg = Chain(&e).to_string();
    assert!(msg.starts_with(&format!("in {}: ", bad.display())), "{msg}");
    assert!(
        msg.contains("wrong header")
            && msg.contains("tau,amp,spfreq,tau_amp,tau_spf,amp_nom,spf_nom"),
        "{msg}"
    );
    // A short row is refused too.
    std::fs::write(&bad, format!("{}\n1,2,3\n", OBS_HEADER.join(","))).unwrap();
    assert!(
        Chain(&probs(&blob, &bad, &tmp("out.csv"), false).unwrap_err())
            .to_string()
            .contains("3 values")
    );
}
