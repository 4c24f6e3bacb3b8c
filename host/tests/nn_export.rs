//! Our networks and their firmware float description compute the same function.

use ganglion_firmware::nn::FloatNet;
use ganglion_host::nn::layers::{sigmoid, softmax};
use ganglion_host::nn::{Mlp, RecurrentConfig, RecurrentNet, SplitMix64};

fn close(a: &[f64], b: &[f32], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (x, y) in a.iter().zip(b) {
        assert!(
            (x - *y as f64).abs() < tol,
            "{what}: firmware {x} vs ours {y}"
        );
    }
}

#[test]
fn snake_actor_and_critics_match_floatnet() {
    let mut rng = SplitMix64::new(11);
    let actor: Mlp = Mlp::snake_actor(&mut rng);
    let critic: Mlp = Mlp::snake_critic(&mut rng);
    let fa = actor.to_firmware_floatnet().unwrap();
    let fc = critic.to_firmware_floatnet().unwrap();
    assert!(Mlp::<f32>::paper_snake_critic(&mut rng)
        .to_firmware_floatnet()
        .is_ok());
    let mut wa = actor.workspace(1);
    let mut wc = critic.workspace(1);
    for k in 0..20 {
        let x: Vec<f32> = (0..7).map(|_| rng.uniform(-2.0, 2.0) as f32).collect();
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let z = actor.forward(&x, 1, &mut wa).to_vec();
        let mut p = vec![0f32; 9];
        softmax(&z, &mut p);
        let oa = fa.forward(&mut fa.new_state(), &x64).unwrap();
        close(&oa.probs, &p, 1e-5, &format!("actor probs {k}"));
        let v = critic.forward(&x, 1, &mut wc).to_vec();
        let oc = fc.forward(&mut fc.new_state(), &x64).unwrap();
        close(&oc.values, &v, 1e-4, &format!("critic value {k}"));
    }
}

#[test]
fn hexapod_network_matches_floatnet_over_a_sequence() {
    let mut rng = SplitMix64::new(12);
    let mut net: RecurrentNet = RecurrentNet::hexapod(&mut rng);
    // Non-zero biases everywhere so the bias paths and gate order are exercised.
    for v in net.params.iter_mut() {
        if *v == 0.0 {
            *v = rng.uniform(-0.1, 0.1) as f32;
        }
    }
    let f: FloatNet = net.to_firmware_floatnet().unwrap();
    let steps = 20;
    let x: Vec<f32> = (0..steps * 7)
        .map(|_| rng.uniform(-1.0, 1.0) as f32)
        .collect();
    let mut ws = net.workspace(steps);
    let out = net.forward(&x, steps, &net.zero_state(), &mut ws);
    let mut st = f.new_state();
    for t in 0..steps {
        let x64: Vec<f64> = x[t * 7..t * 7 + 7].iter().map(|&v| v as f64).collect();
        let o = f.forward(&mut st, &x64).unwrap();
        let mut p = vec![0f32; 3];
        softmax(&out.policy_logits[t * 3..t * 3 + 3], &mut p);
        close(&o.probs, &p, 1e-4, &format!("probs t={t}"));
        close(
            &o.values,
            &out.value[t..t + 1],
            1e-4,
            &format!("value t={t}"),
        );
        let aux: Vec<f32> = out.aux_logits[t * 2..t * 2 + 2]
            .iter()
            .map(|&z| sigmoid(z))
            .collect();
        close(&o.aux, &aux, 1e-4, &format!("aux t={t}"));
    }
}

#[test]
fn factored_heads_are_not_exportable() {
    let net: RecurrentNet = RecurrentNet::new(
        RecurrentConfig::centralized_factored(),
        &mut SplitMix64::new(1),
    );
    assert!(net.to_firmware_floatnet().is_err());
    let joint: RecurrentNet = RecurrentNet::new(
        RecurrentConfig::centralized_joint(),
        &mut SplitMix64::new(1),
    );
    assert!(joint.to_firmware_floatnet().is_ok());
}
