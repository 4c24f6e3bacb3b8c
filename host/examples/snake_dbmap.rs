//! Diagnosis: mean speed over the next gait cycle (177 ticks) against the window-2 shape, binned,
//! over a snake database. `cargo run --release -p ganglion-host --example snake_dbmap -- DB`
use ganglion_host::snake::db::Db;

fn main() -> anyhow::Result<()> {
    let path = std::env::args().nth(1).unwrap_or_else(|| "db.gsnk".into());
    let db = Db::load(std::path::Path::new(&path))?;
    let pi = std::f32::consts::PI;
    let (na, ns) = (8usize, 6usize);
    let mut sum = vec![0f64; na * ns];
    let mut cnt = vec![0usize; na * ns];
    let (mut neg, mut all) = (0usize, 0usize);
    for t in &db.trials {
        let n = t.ticks();
        for k in (100..n.saturating_sub(177)).step_by(20) {
            let o = t.obs(k, 2);
            let (a, s) = (o[1], o[2] / pi);
            all += 1;
            if a < 0.0 {
                neg += 1;
                continue;
            }
            let p0 = t.pos(k);
            let p1 = t.pos(k + 177);
            let mut d = ((p1[0] - p0[0]).powi(2) + (p1[1] - p0[1]).powi(2)).sqrt() as f64;
            if std::env::var("DBMAP_REWARD").is_ok() {
                // The training reward of an 89-step episode from k (tanh linear here): 100 P_89.
                let len: usize = std::env::var("DBMAP_LEN")
                    .ok()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(89);
                let p2 = t.pos(k + len.min(177));
                d = 100.0 * ((p2[0] - p0[0]).powi(2) + (p2[1] - p0[1]).powi(2)) as f64;
            }
            let ia = ((a / 0.3) as isize).clamp(0, na as isize - 1) as usize;
            let is = (((s - 1.5) / 0.5) as isize).clamp(0, ns as isize - 1) as usize;
            sum[ia * ns + is] += d;
            cnt[ia * ns + is] += 1;
        }
    }
    print!("A\\S/pi ");
    for is in 0..ns {
        print!(
            "  {:>4.1}-{:<4.1}  ",
            1.5 + 0.5 * is as f32,
            2.0 + 0.5 * is as f32
        );
    }
    println!();
    for ia in 0..na {
        print!("{:.1}-{:.1} ", 0.3 * ia as f32, 0.3 * (ia + 1) as f32);
        for is in 0..ns {
            let c = cnt[ia * ns + is];
            if c > 5 {
                let m = sum[ia * ns + is] / c as f64;
                let shown = if std::env::var("DBMAP_REWARD").is_ok() {
                    m
                } else {
                    1.0 / m
                };
                print!(" {:5.2} ({:4}) ", shown, c);
            } else {
                print!("      -       ");
            }
        }
        println!();
    }
    println!("{neg} of {all} samples with A < 0 (left out)");
    println!("(cycles per metre = 1 / metres per 177 ticks, or with DBMAP_REWARD the mean 100 P_89; samples in brackets)");
    Ok(())
}
