//! Diagnosis: a trained snake critic's value over the shape (A, S), averaged over the phase,
//! at the database's mean torques. `cargo run --release -p ganglion-host --example snake_critic -- RUN_DIR`
use ganglion_host::snake::train::load_nets;

fn main() -> anyhow::Result<()> {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "runs/snake".into());
    let (nets, meta) = load_nets(std::path::Path::new(&dir))?;
    let _ = meta;
    let pi = std::f32::consts::PI;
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
            let mut xs = Vec::new();
            for k in 0..20 {
                xs.extend_from_slice(&[k as f32 / 20.0, a, s * pi, 2.85, 0.33, pi / 4.0, 3.0 * pi]);
            }
            let v = nets.critic.forward(&xs, 20, &mut ws);
            print!(" {:6.3}", v.iter().sum::<f32>() / 20.0);
        }
        println!();
    }
    Ok(())
}
