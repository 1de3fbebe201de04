//! Trajectories and their statistics: the paper's 20-point windows, their observed and future
//! halves, and summaries of sampled futures (mean, geometric median).

use super::msg::{HORIZON, Point};

/// Number of points in one window of the paper's files: 10 observed, then 10 future.
pub const WINDOW_POINTS: usize = 2 * HORIZON;

/// One trajectory of a window file: 10 observed points then 10 future points.
pub type Trajectory = [Point; WINDOW_POINTS];

/// Splits a trajectory into its observed and future halves.
pub fn split(t: &Trajectory) -> ([Point; HORIZON], [Point; HORIZON]) {
    (
        std::array::from_fn(|k| t[k]),
        std::array::from_fn(|k| t[HORIZON + k]),
    )
}

/// Predictions for one window: K samples and their mean.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    pub mean: [Point; HORIZON],
    pub samples: Vec<[Point; HORIZON]>,
}

/// The per-point mean of samples (zeros for none).
pub fn mean_of(samples: &[[Point; HORIZON]]) -> [Point; HORIZON] {
    let n = samples.len().max(1) as f64;
    std::array::from_fn(|t| {
        std::array::from_fn(|a| samples.iter().map(|s| s[t][a]).sum::<f64>() / n)
    })
}

/// The per-point geometric (spatial) median of samples: the point with the least summed distance
/// to them, the summary that minimises expected displacement error (the mean minimises squared
/// error). Weiszfeld's iteration from the mean; zeros for none.
pub fn median_of(samples: &[[Point; HORIZON]]) -> [Point; HORIZON] {
    use nalgebra::Vector3;
    let mean = mean_of(samples);
    std::array::from_fn(|t| {
        let pts: Vec<Vector3<f64>> = samples.iter().map(|s| Vector3::from(s[t])).collect();
        let mut m = Vector3::from(mean[t]);
        for _ in 0..100 {
            let (mut num, mut den) = (Vector3::zeros(), 0.0);
            for p in &pts {
                // A sample at the estimate would divide by zero; its pull is then nil anyway.
                let w = 1.0 / (p - m).norm().max(1e-9);
                num += p * w;
                den += w;
            }
            if den == 0.0 {
                break;
            }
            let next = num / den;
            let step = (next - m).norm();
            m = next;
            if step < 1e-9 {
                break;
            }
        }
        [m.x, m.y, m.z]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_is_the_point_of_least_summed_distance() {
        // Step 0: four corners of a square and a far outlier; the median stays inside the square
        // where the mean is dragged out. Step 1: three collinear points, the median is the middle.
        let pts: [[f64; 3]; 5] = [
            [0.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [2.0, 2.0, 0.0],
            [100.0, 1.0, 0.0],
        ];
        let samples: Vec<[Point; HORIZON]> = (0..5)
            .map(|i| {
                let mut s = [[0.0; 3]; HORIZON];
                s[0] = pts[i];
                s[1] = [
                    [0.0, 0.0, 0.0],
                    [1.0, 0.0, 0.0],
                    [10.0, 0.0, 0.0],
                    [1.0, 0.0, 0.0],
                    [1.0, 0.0, 0.0],
                ][i];
                s
            })
            .collect();
        let m = median_of(&samples);
        let cost = |c: [f64; 3], t: usize| -> f64 {
            samples
                .iter()
                .map(|s| crate::core::stats::dist(&s[t], &c))
                .sum()
        };
        assert!(m[0][0] < 3.0, "median {:?} dragged by the outlier", m[0]);
        assert!((m[1][0] - 1.0).abs() < 1e-6, "{:?}", m[1]);
        // No nearby point does better.
        for (t, mt) in m.iter().enumerate().take(2) {
            for d in [
                [0.01, 0.0, 0.0],
                [-0.01, 0.0, 0.0],
                [0.0, 0.01, 0.0],
                [0.0, -0.01, 0.0],
            ] {
                let c = [mt[0] + d[0], mt[1] + d[1], mt[2] + d[2]];
                assert!(cost(*mt, t) <= cost(c, t) + 1e-9, "step {t}");
            }
        }
    }
}
