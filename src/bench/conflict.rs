//! `touchdown bench conflict`: the conflict stage's cost with its spatial grid beside the same
//! stage judging all pairs (one grid cell holds every vehicle), on simulated fleets: vehicles
//! at random places in a square (dense like a busy vertiport, sparse like a city), each moving
//! straight at 2–8 m/s, every vehicle's prediction updated once a round with K samples that
//! spread with the horizon. Both runs see the same predictions in the same order.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::median;
use crate::core::msg::{HORIZON, Point, Prediction};
use crate::stages::conflict::{ConflictConfig, ConflictStage};

const DT: f64 = 0.1;

/// One measured configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Figures {
    pub layout: String,
    pub vehicles: usize,
    pub index: &'static str,
    /// Median over rounds of wall µs per vehicle update.
    pub us_per_update: f64,
    pub pairs_per_s: f64,
    /// Process CPU over wall.
    pub cores: f64,
    pub judged: u64,
    pub culled: u64,
    pub messages: usize,
}

/// The fleet's predictions for `rounds` rounds, in the order they are fed.
pub fn fleet(
    vehicles: usize,
    side: f64,
    samples: usize,
    rounds: usize,
    seed: u64,
) -> Vec<Vec<Prediction>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 1.0).unwrap_or_else(|_| unreachable!("unit normal"));
    let start: Vec<(Point, Point)> = (0..vehicles)
        .map(|_| {
            let p = [
                rng.random_range(0.0..side),
                rng.random_range(0.0..side),
                rng.random_range(5.0..50.0),
            ];
            let (h, s) = (
                rng.random_range(0.0..std::f64::consts::TAU),
                rng.random_range(2.0..8.0),
            );
            (p, [s * h.cos(), s * h.sin(), rng.random_range(-1.0..0.0)])
        })
        .collect();
    (0..rounds)
        .map(|r| {
            let t0 = r as f64 * DT;
            start
                .iter()
                .enumerate()
                .map(|(i, (p, v))| {
                    let at = |k: usize, off: Point| -> Point {
                        let t = t0 + (k + 1) as f64 * DT;
                        std::array::from_fn(|a| p[a] + v[a] * t + off[a] * (k + 1) as f64 * 0.05)
                    };
                    let points = std::array::from_fn(|k| at(k, [0.0; 3]));
                    let clouds = (0..samples)
                        .map(|_| {
                            let off: Point = std::array::from_fn(|_| noise.sample(&mut rng));
                            std::array::from_fn(|k| at(k, off))
                        })
                        .collect::<Vec<[Point; HORIZON]>>();
                    Prediction {
                        site: "bench".into(),
                        vehicle: format!("v{i:05}"),
                        frame: "site-enu".into(),
                        model: "gan".into(),
                        model_version: "bench".into(),
                        window_seq: r as u64,
                        t_last_ns: (t0 * 1e9).round() as i64,
                        dt: DT,
                        points,
                        samples: (samples > 0).then_some(clouds),
                        cov: None,
                        window_created_ns: 0,
                        predicted_ns: 0,
                    }
                })
                .collect()
        })
        .collect()
}

/// Feeds `rounds` to a fresh stage with `cfg`; the first round fills it and is not timed.
pub fn measure(
    layout: &str,
    index: &'static str,
    cfg: &ConflictConfig,
    rounds: &[Vec<Prediction>],
) -> Figures {
    let mut stage = ConflictStage::new(cfg.clone(), "bench");
    let mut per_update = Vec::new();
    let mut messages = 0;
    let (mut wall, mut judged_timed) = (0.0, 0u64);
    let cpu = cpu_time::ProcessTime::now();
    let mut cpu_timed = 0.0;
    for (r, round) in rounds.iter().enumerate() {
        let before = stage.counts().judged;
        let c0 = cpu.elapsed().as_secs_f64();
        let t = Instant::now();
        for p in round {
            messages += stage.update(p.clone()).conflicts.len();
        }
        let took = t.elapsed().as_secs_f64();
        if r > 0 {
            per_update.push(took / round.len().max(1) as f64 * 1e6);
            wall += took;
            cpu_timed += cpu.elapsed().as_secs_f64() - c0;
            judged_timed += stage.counts().judged - before;
        }
    }
    let c = stage.counts();
    Figures {
        layout: layout.to_string(),
        vehicles: rounds.first().map_or(0, Vec::len),
        index,
        us_per_update: median(&per_update),
        pairs_per_s: judged_timed as f64 / wall.max(1e-12),
        cores: cpu_timed / wall.max(1e-12),
        judged: c.judged,
        culled: c.culled,
        messages,
    }
}

/// Grid and all pairs for each fleet size and layout (`(name, side in m)`).
pub fn run(
    sizes: &[usize],
    layouts: &[(&str, f64)],
    samples: usize,
    rounds: usize,
    seed: u64,
) -> Vec<Figures> {
    let grid = ConflictConfig::default();
    let all_pairs = ConflictConfig {
        cull_distance: 1e12,
        ..ConflictConfig::default()
    };
    let mut out = Vec::new();
    for &(layout, side) in layouts {
        for &n in sizes {
            let f = fleet(n, side, samples, rounds + 1, seed);
            out.push(measure(layout, "grid", &grid, &f));
            out.push(measure(layout, "all pairs", &all_pairs, &f));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The grid judges fewer pairs than all pairs on a sparse fleet and finds the same
    /// conflicts; every pair is either judged, culled or stale.
    #[test]
    fn the_grid_finds_what_all_pairs_find_with_fewer_pairs() {
        let f = run(&[40], &[("sparse", 400.0)], 4, 3, 1);
        let (grid, all) = (&f[0], &f[1]);
        assert_eq!((grid.index, all.index), ("grid", "all pairs"));
        assert_eq!(grid.messages, all.messages, "{f:?}");
        assert!(grid.judged < all.judged, "{f:?}");
        assert_eq!(all.culled, 0, "{f:?}");
        assert!(grid.us_per_update.is_finite() && grid.cores >= 0.0, "{f:?}");
    }
}
