//! touchdown's GMR against the outside references: the Python `gmr` package (2.0.3), whose
//! conditionals of the same mixtures on the same inputs are the same weights, means and
//! covariances, and scikit-learn's `GaussianMixture`, whose `reg_covar` is what the isotropic
//! regularisation of `touchdown fit gmr` claims to be.

use crate::common;

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use touchdown::predict::gmr::fit::{FitConfig, RegKind, fit};
use touchdown::predict::gmr::{Conditioner, Gmm};

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// A random SPD matrix with eigenvalues spread log-uniformly over `min_eig..max_eig`.
fn spd(rng: &mut ChaCha8Rng, d: usize, min_eig: f64, max_eig: f64) -> DMatrix<f64> {
    let a = DMatrix::from_fn(d, d, |_, _| normal(rng));
    let q = a.qr().q();
    let eig = DVector::from_fn(d, |i, _| {
        let f = if d > 1 {
            i as f64 / (d - 1) as f64
        } else {
            0.0
        };
        (min_eig.ln() + f * (max_eig.ln() - min_eig.ln())).exp()
    });
    let m = &q * DMatrix::from_diagonal(&eig) * q.transpose();
    (&m + m.transpose()) * 0.5
}

fn mixture(
    rng: &mut ChaCha8Rng,
    k: usize,
    d: usize,
    min_eig: f64,
    max_eig: f64,
    scale0: f64,
) -> Gmm {
    let mut s = DMatrix::identity(d, d);
    s[(0, 0)] = scale0;
    let priors: Vec<f64> = (0..k).map(|_| rng.random_range(0.2..1.0)).collect();
    let total: f64 = priors.iter().sum();
    Gmm {
        priors: priors.iter().map(|p| p / total).collect(),
        means: (0..k)
            .map(|_| &s * DVector::from_fn(d, |_, _| 2.0 * normal(rng)))
            .collect(),
        covariances: (0..k)
            .map(|_| &s * spd(rng, d, min_eig, max_eig) * &s)
            .collect(),
    }
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

fn flat(v: &serde_json::Value) -> Vec<f64> {
    match v {
        serde_json::Value::Array(a) => a.iter().flat_map(flat).collect(),
        other => vec![other.as_f64().unwrap()],
    }
}

/// Runs a Python peer of `tests/peers/` on a spec file and returns the JSON it prints.
fn peer(script: &str, spec: &std::path::Path) -> serde_json::Value {
    let out = std::process::Command::new(common::python())
        .arg(common::root().join("tests/peers").join(script))
        .arg(spec)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{script}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn compare(name: &str, gmm: &Gmm, dx: usize, xs: &[DVector<f64>]) {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.json");
    let json = serde_json::json!({
        "priors": gmm.priors,
        "means": gmm.means.iter().map(|m| m.iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>(),
        "covariances": gmm.covariances.iter().map(|c| c.row_iter().map(|r| r.iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "dx": dx,
        "xs": xs.iter().map(|x| x.iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>(),
    });
    std::fs::write(&spec, json.to_string()).unwrap();
    let want: Vec<serde_json::Value> =
        serde_json::from_value(peer("gmr_reference.py", &spec)).unwrap();
    // One answer per input: a peer that printed nothing (or less) must fail, not pass.
    assert_eq!(
        want.len(),
        xs.len(),
        "{name}: gmr_reference.py answered {} of {} inputs",
        want.len(),
        xs.len()
    );
    let cond = Conditioner::new(gmm, dx).unwrap();
    let covs = cond.component_covariances();
    let mut worst = [0.0f64; 4];
    for (x, w) in xs.iter().zip(&want) {
        let c = cond.condition(x);
        worst[0] = worst[0].max(rel_err(&c.weights, &flat(&w["weights"])));
        let means: Vec<f64> = c.means.iter().flat_map(|m| m.iter().copied()).collect();
        worst[1] = worst[1].max(rel_err(&means, &flat(&w["means"])));
        let cv: Vec<f64> = covs
            .iter()
            .flat_map(|m| {
                m.row_iter()
                    .flat_map(|r| r.iter().copied().collect::<Vec<_>>())
                    .collect::<Vec<_>>()
            })
            .collect();
        worst[2] = worst[2].max(rel_err(&cv, &flat(&w["covariances"])));
        worst[3] = worst[3].max(rel_err(c.mean.as_slice(), &flat(&w["mean"])));
    }
    eprintln!(
        "{name}: worst relative differences weights {:.1e}, means {:.1e}, covariances {:.1e}, mixture mean {:.1e}",
        worst[0], worst[1], worst[2], worst[3]
    );
    for (what, e) in ["weights", "means", "covariances", "mixture mean"]
        .iter()
        .zip(worst)
    {
        assert!(
            e < 1e-9,
            "{name}: {what} differ from gmr by {e:.2e} (relative)"
        );
    }
}

fn inputs(rng: &mut ChaCha8Rng, gmm: &Gmm, dx: usize, n: usize) -> Vec<DVector<f64>> {
    (0..n)
        .map(|i| {
            // Near a component's mean, so that several components carry weight.
            let k = i % gmm.components();
            let m = gmm.means[k].rows(0, dx).into_owned();
            let sd = DVector::from_fn(dx, |j, _| gmm.covariances[k][(j, j)].sqrt());
            m + sd.map(|s| s * 0.7 * normal(rng))
        })
        .collect()
}

#[test]
fn conditionals_match_the_python_gmr_package() {
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let cases = [
        (
            "well conditioned",
            mixture(&mut rng, 3, 8, 0.5, 3.0, 1.0),
            4,
        ),
        (
            "ill conditioned (cond 1e6)",
            mixture(&mut rng, 4, 10, 1e-4, 1e2, 1.0),
            5,
        ),
        (
            "a feature scaled by 1e4",
            mixture(&mut rng, 3, 8, 0.3, 2.0, 1e4),
            3,
        ),
        (
            "trajectory-sized (60 = 30 + 30)",
            mixture(&mut rng, 3, 60, 0.1, 10.0, 1.0),
            30,
        ),
    ];
    for (name, gmm, dx) in cases {
        let xs = inputs(&mut rng, &gmm, dx, 40);
        compare(name, &gmm, dx, &xs);
    }
}

#[test]
fn the_golden_value_of_gmrs_own_tests() {
    // gmr's test_gmm.py: GMM(2 components, priors [.5, .5], means [[0, 1], [1, 2]], identity
    // covariances) predicting index 1 from x0 = 0 gives 1.37754067.
    let gmm = Gmm {
        priors: vec![0.5, 0.5],
        means: vec![
            DVector::from_vec(vec![0.0, 1.0]),
            DVector::from_vec(vec![1.0, 2.0]),
        ],
        covariances: vec![DMatrix::identity(2, 2); 2],
    };
    let y = Conditioner::new(&gmm, 1)
        .unwrap()
        .condition(&DVector::from_vec(vec![0.0]))
        .mean[0];
    assert!((y - 1.37754067).abs() < 5e-9, "{y}");
    compare("golden", &gmm, 1, &[DVector::from_vec(vec![0.0])]);
}

#[test]
fn an_isotropic_fit_is_scikit_learns_reg_covar_fixed_point() {
    // Two clusters whose dimensions differ in scale by 100 (sd 0.1, 1, 10), as a window's
    // heights and distances do: the isotropic floor (1% of the mean variance, about 30 here)
    // swamps the tight dimension, a per-dimension one would not, so a wrong kind or base fails.
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let (d, n) = (3, 600);
    let sd = [0.1, 1.0, 10.0];
    let centre = [[0.0, 0.0, 0.0], [20.0, -50.0, 100.0]];
    let data = DMatrix::from_fn(d, n, |i, j| centre[j % 2][i] + sd[i] * normal(&mut rng));
    let reg = 0.01;
    let cfg = FitConfig {
        components: 2,
        restarts: 1,
        max_iter: 1000,
        tol: 1e-12,
        reg,
        reg_kind: RegKind::Isotropic,
        seed: 3,
    };
    let ours = fit(&data, &cfg, &mut |_, _, _| {}).unwrap();
    assert!(ours.converged);
    let rows = |m: &DMatrix<f64>| -> Vec<Vec<f64>> {
        m.row_iter().map(|r| r.iter().copied().collect()).collect()
    };
    let spec = serde_json::json!({
        "data": rows(&data.transpose()),
        "reg": reg,
        "means_init": ours.gmm.means.iter().map(|m| m.iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>(),
    });
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("spec.json");
    std::fs::write(&path, spec.to_string()).unwrap();
    let want = peer("gmr_sklearn_fit.py", &path);
    assert_eq!(want["converged"], true);
    let reg_covar = want["reg_covar"].as_f64().unwrap();
    assert!(
        reg_covar > 10.0 * sd[0] * sd[0],
        "the floor is not the tight dimension's"
    );
    let priors = rel_err(&ours.gmm.priors, &flat(&want["priors"]));
    let means: Vec<f64> = ours
        .gmm
        .means
        .iter()
        .flat_map(|m| m.iter().copied())
        .collect();
    let means = rel_err(&means, &flat(&want["means"]));
    let covs: Vec<f64> = ours
        .gmm
        .covariances
        .iter()
        .flat_map(|c| rows(c).into_iter().flatten())
        .collect();
    let covs = rel_err(&covs, &flat(&want["covariances"]));
    eprintln!(
        "reg_covar {reg_covar:.3}: relative differences priors {priors:.1e}, means {means:.1e}, covariances {covs:.1e}"
    );
    for (what, e) in [("priors", priors), ("means", means), ("covariances", covs)] {
        assert!(
            e < 1e-6,
            "{what} differ from scikit-learn by {e:.2e} (relative)"
        );
    }
    // The tight dimension's variance is its own (0.01) plus the floor, in both.
    for c in &ours.gmm.covariances {
        assert!((c[(0, 0)] - (sd[0] * sd[0] + reg_covar)).abs() < 0.1 * reg_covar);
    }
}
