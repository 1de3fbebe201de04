//! The bigger subcommands' glue: argument checks, data loading, progress, printing.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::{ConventionArg, FitCommand};
use touchdown::dataset::{self, Labelled};
use touchdown::eval::split;
use touchdown::gmr::fit::FitConfig;
use touchdown::gmr::model::{Convention, GmrModel};
use touchdown::gmr::train::{Components, TrainConfig, train};

/// Is this a window file (`traj_id,…`) rather than a flight log?
fn is_window_file(path: &Path) -> Result<bool> {
    if path.extension().is_some_and(|e| e == "parquet") {
        return Ok(false);
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(text
        .lines()
        .next()
        .is_some_and(|l| l.trim_start().starts_with("traj_id")))
}

pub fn fit(cmd: FitCommand) -> Result<()> {
    let FitCommand::Gmr {
        data,
        index,
        dt,
        max_gap,
        stride,
        exclude_flights,
        components,
        convention,
        restarts,
        max_iter,
        reg,
        seed,
        val_fraction,
        frame,
        out,
        name,
    } = cmd;
    if reg.is_empty() || reg.iter().any(|r| !(r.is_finite() && *r >= 0.0)) {
        bail!("--reg values must be finite and >= 0");
    }
    if !(0.0..1.0).contains(&val_fraction) || val_fraction == 0.0 {
        bail!("--val-fraction must be in (0, 1)");
    }
    let kinds: Vec<bool> = data
        .iter()
        .map(|p| is_window_file(p))
        .collect::<Result<_>>()?;
    let windows = kinds.iter().all(|k| *k);
    if !windows && kinds.iter().any(|k| *k) {
        bail!("--data mixes window files and flight logs");
    }
    let items: Vec<Labelled> = if windows {
        let mut v = Vec::new();
        for p in &data {
            v.extend(dataset::from_window_file(p, index.as_deref())?);
        }
        v
    } else {
        let Some(dt) = dt else {
            bail!("raw flight logs need --dt (the window stage's)")
        };
        let paths: Vec<&Path> = data.iter().map(PathBuf::as_path).collect();
        let all = dataset::from_flights(&paths, dt, max_gap, &exclude_flights)?;
        // Every stride-th of each flight; from_flights yields each flight's trajectories together.
        let mut seen: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
        all.into_iter()
            .filter(|l| {
                let n = seen.entry(l.flight.clone()).or_insert(0);
                *n += 1;
                (*n - 1) % stride.max(1) == 0
            })
            .collect()
    };
    if items.is_empty() {
        bail!("no trajectories in {data:?}");
    }
    let (train_set, val_set, val_flights) = dataset::split_by_flight(items, val_fraction, seed);
    let flights = |s: &[Labelled]| {
        s.iter()
            .map(|l| &l.flight)
            .collect::<std::collections::BTreeSet<_>>()
            .len()
    };
    eprintln!(
        "{} training trajectories from {} flights, {} validation from {} flights",
        train_set.len(),
        flights(&train_set),
        val_set.len(),
        val_flights.len()
    );
    let comps = if components == "auto" {
        let max = (train_set.len() / 100).clamp(1, 16);
        Components::Auto(
            [1, 2, 3, 4, 6, 8, 12, 16]
                .into_iter()
                .filter(|k| *k <= max)
                .collect(),
        )
    } else {
        Components::Fixed(
            components
                .parse()
                .context("--components must be a number or auto")?,
        )
    };
    let conventions = match convention {
        ConventionArg::Absolute => vec![Convention::Absolute],
        ConventionArg::Relative => vec![Convention::Relative],
        ConventionArg::Both => vec![Convention::Absolute, Convention::Relative],
    };
    let name = name.unwrap_or_else(|| {
        out.file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or("gmr".into())
    });
    let split = if windows {
        match &index {
            Some(_) => format!(
                "by source flight (windows_index.csv), {val_fraction} of flights held out, seed {seed}"
            ),
            None => {
                format!("by trajectory (each its own flight), {val_fraction} held out, seed {seed}")
            }
        }
    } else {
        format!(
            "by flight, {val_fraction} of flights held out, seed {seed}; excluded: {exclude_flights:?}"
        )
    };
    let cfg = TrainConfig {
        name: name.clone(),
        components: comps,
        conventions,
        fit: FitConfig {
            components: 0,
            restarts,
            max_iter,
            tol: 1e-6,
            reg: reg.first().copied().unwrap_or(1e-4),
            seed,
        },
        regs: reg.clone(),
        dt,
        frame,
        data: data.iter().map(|p| p.display().to_string()).collect(),
        split,
        val_flights,
    };
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
            .unwrap_or(ProgressStyle::default_spinner()),
    );
    let t = Instant::now();
    let (file, tried) = train(&train_set, &val_set, &cfg, &mut |label, r, it, ll| {
        bar.set_message(format!(
            "{label} restart {r} iteration {it} log-likelihood {ll:.4}"
        ));
        bar.tick();
    })?;
    bar.finish_and_clear();
    eprintln!(
        "| convention | components | reg | val ADE | val log-lik | fit s |\n|---|---|---|---|---|---|"
    );
    for c in &tried {
        eprintln!(
            "| {:?} | {} | {:e} | {:.4} | {:.2} | {:.1} |",
            c.convention, c.components, c.reg, c.val_ade, c.val_log_likelihood, c.seconds
        );
    }
    let path = out.join("gmr.json");
    file.save(&path)?;
    println!(
        "wrote {} ({:?}, {} components, val ADE {:.4}, CV {:.4}) in {:.1} s",
        path.display(),
        file.convention,
        file.components,
        file.val_ade.iter().sum::<f64>() / file.val_ade.len() as f64,
        file.val_ade_cv.iter().sum::<f64>() / file.val_ade_cv.len() as f64,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Runs a measuring script of tests/peers with `args`; its stdout is one JSON object.
fn run_peer(python: &Path, script: &str, args: &[std::ffi::OsString]) -> Result<serde_json::Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/peers")
        .join(script);
    let out = std::process::Command::new(python)
        .arg(&script)
        .args(args)
        .output()
        .with_context(|| format!("running {}", script.display()))?;
    if !out.status.success() {
        bail!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn bench_gmr(
    model_path: &Path,
    data: &Path,
    batches: &[usize],
    repeat: usize,
    python: Option<&Path>,
) -> Result<()> {
    let model = GmrModel::load(model_path)?;
    let trajs = touchdown::data::read_windows(data)?;
    let obs: Vec<_> = trajs.iter().map(|t| split(t).0).collect();
    if obs.is_empty() || repeat == 0 {
        bail!("need windows and --repeat >= 1");
    }
    let mut rows = Vec::new();
    for &b in batches {
        if b == 0 {
            bail!("batch sizes must be >= 1");
        }
        // Enough windows for a measurable run, cycling through the file.
        let n = (b * (2048 / b).max(1)).max(b);
        let inputs: Vec<_> = (0..n).map(|i| obs[i % obs.len()]).collect();
        let mut per_window = Vec::new();
        for _ in 0..repeat {
            let t = Instant::now();
            if b == 1 {
                for o in &inputs {
                    std::hint::black_box(model.predict(o));
                }
            } else {
                for chunk in inputs.chunks(b) {
                    std::hint::black_box(model.predict_batch(chunk));
                }
            }
            per_window.push(t.elapsed().as_secs_f64() / n as f64);
        }
        rows.push((b, median(per_window)));
    }
    let batch_list: Vec<String> = batches.iter().map(|b| b.to_string()).collect();
    let args: Vec<std::ffi::OsString> = vec![
        model_path.into(),
        data.into(),
        "--batch".into(),
        batch_list.join(",").into(),
        "--repeat".into(),
        repeat.to_string().into(),
    ];
    let py = python
        .map(|py| run_peer(py, "gmr_bench.py", &args))
        .transpose()?;
    println!(
        "GMR predict, {} ({} components, {:?}), median of {repeat} runs, per window:\n",
        model_path.display(),
        model.file.components,
        model.file.convention
    );
    println!("| batch | touchdown (Rust) | Python gmr 2.0.3 | ratio |\n|---|---|---|---|");
    for (b, rust) in rows {
        let p = py.as_ref().and_then(|v| v[b.to_string()].as_f64());
        match p {
            Some(p) => println!(
                "| {b} | {:.2} µs | {:.2} µs | {:.0}x |",
                rust * 1e6,
                p * 1e6,
                p / rust
            ),
            None => println!("| {b} | {:.2} µs | – | – |", rust * 1e6),
        }
    }
    Ok(())
}

pub fn bench_gan(
    dir: &Path,
    data: &Path,
    k: usize,
    batches: &[usize],
    repeat: usize,
    python: Option<&Path>,
) -> Result<()> {
    let mut g = touchdown::gan::Generator::open(dir, 1)?;
    let trajs = touchdown::data::read_windows(data)?;
    let obs: Vec<_> = trajs.iter().map(|t| split(t).0).collect();
    if obs.is_empty() || repeat == 0 || k == 0 || batches.contains(&0) {
        bail!("need windows, --samples >= 1, --repeat >= 1 and batch sizes >= 1");
    }
    let mut rows = Vec::new();
    for &b in batches {
        let n = (b * (2048 / b).max(1)).max(b);
        let inputs: Vec<_> = (0..n).map(|i| obs[i % obs.len()]).collect();
        let z: Vec<f32> = (0..n)
            .flat_map(|i| {
                touchdown::gan::window_noise(
                    0,
                    "bench",
                    i as u64,
                    k,
                    g.noise_dim,
                    Default::default(),
                )
            })
            .collect();
        let per = k * g.noise_dim;
        let mut per_window = Vec::new();
        for _ in 0..repeat {
            let t = Instant::now();
            for (c, chunk) in inputs.chunks(b).enumerate() {
                std::hint::black_box(g.predict(
                    chunk,
                    &z[c * b * per..(c * b + chunk.len()) * per],
                    k,
                )?);
            }
            per_window.push(t.elapsed().as_secs_f64() / n as f64);
        }
        rows.push((b, median(per_window)));
    }
    let batch_list: Vec<String> = batches.iter().map(|b| b.to_string()).collect();
    let args: Vec<std::ffi::OsString> = vec![
        dir.into(),
        data.into(),
        "--samples".into(),
        k.to_string().into(),
        "--batch".into(),
        batch_list.join(",").into(),
        "--repeat".into(),
        repeat.to_string().into(),
    ];
    let py = python
        .map(|py| run_peer(py, "gan_bench.py", &args))
        .transpose()?;
    let flops = g.flops()?;
    println!(
        "GAN, {} (K = {k} samples a window, one thread), median of {repeat} runs.\n",
        dir.display()
    );
    println!(
        "FLOPs (matrix products): encoder {:.3} M a window, decoder {:.3} M a sample; a window with K samples: {:.1} M encoded once (touchdown), {:.1} M as K full generator runs (naive), {:.2} M a sample naive.\n",
        flops.encoder / 1e6,
        flops.decoder / 1e6,
        flops.split(k) / 1e6,
        flops.naive(k) / 1e6,
        (flops.encoder + flops.decoder) / 1e6,
    );
    let cols = [
        ("ort_naive", "ORT Python, naive"),
        ("ort_split", "ORT Python, encoder once"),
        ("torch_naive", "PyTorch eager, naive"),
        ("torch_split", "PyTorch eager, encoder once"),
    ];
    let mut head =
        String::from("| batch (windows) | touchdown: µs a window | windows/s | GFLOP/s |");
    let mut rule = String::from("|---|---|---|---|");
    for (_, name) in cols {
        head.push_str(&format!(" {name}: µs a window (ratio) |"));
        rule.push_str("---|");
    }
    println!("{head}\n{rule}");
    for (b, rust) in rows {
        let mut line = format!(
            "| {b} | {:.1} | {:.0} | {:.1} |",
            rust * 1e6,
            1.0 / rust,
            flops.split(k) / rust / 1e9
        );
        for (key, _) in cols {
            match py.as_ref().and_then(|v| v[key][b.to_string()].as_f64()) {
                Some(p) => line.push_str(&format!(" {:.1} ({:.1}x) |", p * 1e6, p / rust)),
                None => line.push_str(" – |"),
            }
        }
        println!("{line}");
    }
    if let Some(why) = py.as_ref().and_then(|v| v["torch_skipped"].as_str()) {
        println!("\nPyTorch skipped: {why}");
    }
    // The stage also draws each window's noise (not in the model timings above).
    let mut noise = Vec::new();
    for design in [
        touchdown::sampling::Design::Antithetic,
        touchdown::sampling::Design::Lhs,
    ] {
        let mut runs = Vec::new();
        // As the stage draws it: appended to one batch buffer.
        let mut buf: Vec<f32> = Vec::with_capacity(1024 * k * g.noise_dim);
        for _ in 0..repeat {
            buf.clear();
            let t = Instant::now();
            for i in 0..1024u64 {
                touchdown::gan::window_noise_into(&mut buf, 0, "bench", i, k, g.noise_dim, design);
            }
            std::hint::black_box(&buf);
            runs.push(t.elapsed().as_secs_f64() / 1024.0);
        }
        noise.push(format!("{design:?} {:.1} µs", median(runs) * 1e6));
    }
    println!(
        "\nDrawing one window's noise ({k} x {}), median of {repeat} runs of 1024 windows: {}.",
        g.noise_dim,
        noise.join(", ")
    );
    if let Some(opt) = py.as_ref().and_then(|v| v["optimizer"].as_object()) {
        println!(
            "\nONNX Runtime's graph optimiser on decoder.onnx (Python, encoder once, batch 64, µs a window; touchdown's sessions use ONNX Runtime's default, all):\n"
        );
        println!("| level | nodes | µs a window | op types |\n|---|---|---|---|");
        for (level, v) in opt {
            let ops: Vec<String> = v["ops"]
                .as_object()
                .map(|o| o.iter().map(|(op, n)| format!("{op} {n}")).collect())
                .unwrap_or_default();
            println!(
                "| {level} | {} | {:.1} | {} |",
                v["nodes"],
                v["seconds_per_window"].as_f64().unwrap_or(f64::NAN) * 1e6,
                ops.join(", ")
            );
        }
    }
    Ok(())
}

/// The score stage's model work: the discriminator on four trajectories a window (the stage
/// scores gan, gmr, cv and the real future), in the stage's batches.
pub fn bench_score(dir: &Path, data: &Path, batches: &[usize], repeat: usize) -> Result<()> {
    let mut d = touchdown::gan::Discriminator::open(dir)?;
    let trajs = touchdown::data::read_windows(data)?;
    if trajs.is_empty() || repeat == 0 || batches.contains(&0) {
        bail!("need windows, --repeat >= 1 and batch sizes >= 1");
    }
    // Four futures a window: the truth, constant velocity, and the two again (the cost depends
    // only on how many trajectories there are).
    let pairs: Vec<_> = trajs
        .iter()
        .map(|t| {
            let (obs, fut) = split(t);
            (obs, fut, touchdown::stages::cv::predict(&obs, 1))
        })
        .collect();
    println!(
        "Score stage model work, {} (4 trajectories a window, one thread), median of {repeat} runs:\n",
        dir.display()
    );
    println!(
        "| batch (windows) | trajectories a run | µs a window | windows/s |\n|---|---|---|---|"
    );
    for &b in batches {
        let n = (b * (2048 / b).max(1)).max(b);
        let windows: Vec<_> = (0..n).map(|i| &pairs[i % pairs.len()]).collect();
        let mut per_window = Vec::new();
        for _ in 0..repeat {
            let t = Instant::now();
            for chunk in windows.chunks(b) {
                let four = chunk
                    .iter()
                    .flat_map(|(o, f, c)| [(o, f), (o, c), (o, f), (o, c)])
                    .collect::<Vec<_>>();
                std::hint::black_box(d.score(four.into_iter())?);
            }
            per_window.push(t.elapsed().as_secs_f64() / n as f64);
        }
        let m = median(per_window);
        println!("| {b} | {} | {:.1} | {:.0} |", 4 * b, m * 1e6, 1.0 / m);
    }
    Ok(())
}
