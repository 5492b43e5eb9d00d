//! Writes the training-speed benchmark's data set: `N` samples of the synthetic NAO-like inverse model
//! (`mlp::synthetic`, 6 pose features -> 4 joint angles), split 80/20 with `SEED` into
//! `OUTDIR/train.csv` and `OUTDIR/test.csv` (header `wx,wy,wz,px,py,pz,t0,t1,t2,t3`, full f64 precision),
//! so the Rust trainer and scikit-learn see exactly the same data.
//!
//! ```text
//! cargo run --release -p softgrasp-engine --example export_bench_data -- OUTDIR [N=10000] [SEED=1]
//! ```

use rand::seq::SliceRandom;
use rand::SeedableRng;
use softgrasp_engine::mlp::synthetic::inverse_model_samples;
use std::io::Write;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).ok_or("usage: export_bench_data OUTDIR [N] [SEED]")?;
    let n: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(10_000);
    let seed: u64 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let (xs, ys) = inverse_model_samples(n, seed);
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed + 1));
    let n_test = n / 5;
    std::fs::create_dir_all(dir)?;
    for (name, idx) in [("test.csv", &order[..n_test]), ("train.csv", &order[n_test..])] {
        let path = std::path::Path::new(dir).join(name);
        let mut f = std::io::BufWriter::new(std::fs::File::create(&path)?);
        writeln!(f, "wx,wy,wz,px,py,pz,t0,t1,t2,t3")?;
        for &i in idx {
            let row: Vec<String> = xs[i].iter().chain(&ys[i]).map(|v| format!("{v:e}")).collect();
            writeln!(f, "{}", row.join(","))?;
        }
        f.flush()?;
        println!("wrote {} ({} samples)", path.display(), idx.len());
    }
    Ok(())
}
