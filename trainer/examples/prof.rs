#![allow(clippy::unwrap_used, clippy::print_stdout)]
use std::time::Instant;
use taco_trainer::cache::Cache;
use taco_trainer::config::TrainConfig;
use taco_trainer::loader::{BatchBuilder, BatchKind};

fn main() {
    let derived = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    for preset in ["cpu", "paper"] {
        let cfg = TrainConfig::preset(preset).unwrap();
        let cache = Cache::build_or_open(
            &derived,
            std::path::Path::new("/tmp/profcache"),
            &cfg,
            |_, _| {},
        )
        .unwrap();
        let eps: Vec<usize> = (0..cache.meta.episodes.len()).collect();
        let mut b = BatchBuilder::new(&cache, &cfg, BatchKind::Windows, &eps, None, 1).unwrap();
        for _ in 0..3 {
            let t0 = Instant::now();
            let raw = b.next_raw();
            let t1 = t0.elapsed();
            let t0 = Instant::now();
            let batch = raw.finish(tch::Device::Cpu);
            let t2 = t0.elapsed();
            println!(
                "{preset}: gather {t1:?} finish {t2:?} {:?}",
                batch.obs[0].size()
            );
        }
    }
}
