//! Diagnosis: a trained snake critic's value over the shape (A, S), averaged over the phase,
//! at the database's mean torques, and the actor's amplitude drift on the same inputs. `cargo run --release -p ganglion-host --example snake_critic -- RUN_DIR`
use ganglion_host::snake::train::load_nets;

fn main() -> anyhow::Result<()> {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "runs/snake".into());
    let (nets, meta) = load_nets(std::path::Path::new(&dir))?;
    let _ = meta;
    let pi = std::f32::consts::PI;
    // 20 phases of one shape at the database's mean torques.
    let rows = |a: f32, s: f32| -> Vec<f32> {
        (0..20)
            .flat_map(|k| [k as f32 / 20.0, a, s * pi, 2.85, 0.33, pi / 4.0, 3.0 * pi])
            .collect()
    };
    let mut ws = nets.critic.workspace(20);
    print!("A\\S/pi");
    let spfs = [1.5f32, 2.0, 2.5, 3.0, 3.5, 4.0];
    for s in spfs {
        print!(" {s:>6.1}");
    }
    println!();
    for ia in 0..12 {
        let a = 0.2 * ia as f32;
        print!("{a:6.1}");
        for s in spfs {
            let xs = rows(a, s);
            let v = nets.critic.forward(&xs, 20, &mut ws);
            print!(" {:6.3}", v.iter().sum::<f32>() / 20.0);
        }
        println!();
    }
    // The actor's drift of the amplitude, P(+A) − P(−A), on the same inputs.
    let mut aws = nets.actor.workspace(20);
    println!("actor P(+A) - P(-A):");
    for ia in 0..12 {
        let a = 0.2 * ia as f32;
        print!("{a:6.1}");
        for s in spfs {
            let xs = rows(a, s);
            let z = nets.actor.forward(&xs, 20, &mut aws).to_vec();
            let mut drift = 0.0;
            for row in z.chunks_exact(9) {
                let m = row.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                let e: Vec<f32> = row.iter().map(|v| (v - m).exp()).collect();
                let sum: f32 = e.iter().sum();
                drift += (e[6] + e[7] + e[8] - e[0] - e[1] - e[2]) / sum;
            }
            print!(" {:6.3}", drift / 20.0);
        }
        println!();
    }
    Ok(())
}
