//! `touchdown bench`: each benchmark beside its reference, measured side by side in one run;
//! medians over `--repeat` runs.

use std::path::Path;

use anyhow::{Context, Result, bail};

use super::args::{BenchCommand, PipelineArgs, overrides};
use touchdown::bench::{median, median_per_item, run_length};
use touchdown::core::trajectory::split;
use touchdown::predict::gmr::model::GmrModel;

pub fn execute(what: BenchCommand) -> Result<()> {
    match what {
        BenchCommand::Pipeline {
            pipeline,
            repeat,
            out,
            against,
            variants,
            json,
            args,
        } => bench_pipeline(
            &pipeline,
            repeat,
            &out,
            &against,
            &variants,
            json.as_deref(),
            &args,
        ),
        BenchCommand::Bus {
            vehicles,
            seconds,
            idle,
            flood,
            buffer,
            links,
            out,
            make_certs,
            json,
        } => bench_bus(
            touchdown::bench::bus::BusBench {
                exe: std::env::current_exe()?,
                dir: out,
                make_certs,
                loads: vehicles,
                seconds,
                idle_seconds: idle,
                flood,
                buffer,
                links,
            },
            json.as_deref(),
        ),
        BenchCommand::Hop {
            vehicles,
            seconds,
            hz,
            transports,
            json,
        } => bench_hop(
            touchdown::bench::hop::HopBench {
                exe: std::env::current_exe()?,
                vehicles,
                seconds,
                hz,
                transports,
            },
            json.as_deref(),
        ),
        BenchCommand::HopPeer {
            transport,
            path,
            endpoint,
            site,
            rate,
            count,
        } => Ok(touchdown::bench::hop::run_peer(
            &touchdown::bench::hop::Peer {
                transport,
                path,
                endpoint,
                site,
                rate,
                count,
            },
        )?),
        BenchCommand::SlowClient {
            pipeline,
            speed,
            delay_ms,
            cases,
            bin,
            out,
            json,
        } => bench_slow_client(
            &pipeline,
            speed,
            delay_ms,
            &cases,
            bin,
            out,
            json.as_deref(),
        ),
        BenchCommand::Soak {
            vehicles,
            rate,
            minutes,
            kill_every,
            seed,
            delay_ms,
            out,
            json,
        } => bench_soak(
            touchdown::bench::soak::SoakBench {
                exe: std::env::current_exe()?,
                root: std::env::current_dir()?,
                out,
                vehicles,
                rate,
                minutes,
                kill_every,
                seed,
                delay: std::time::Duration::from_secs_f64(delay_ms.max(0.0) / 1000.0),
            },
            json.as_deref(),
        ),
        BenchCommand::Mavlink {
            rates,
            seconds,
            aircraft,
            repeat,
        } => bench_mavlink(&rates, seconds, aircraft, repeat),
        BenchCommand::Gan {
            model,
            data,
            samples,
            batch,
            repeat,
            python,
        } => bench_gan(&model, &data, samples, &batch, repeat, python.as_deref()),
        BenchCommand::Score {
            model,
            data,
            batch,
            repeat,
        } => bench_score(&model, &data, &batch, repeat),
        BenchCommand::Precision {
            model,
            data,
            samples,
            batch,
            repeat,
        } => bench_precision(&model, &data, samples, batch, repeat),
        BenchCommand::Gmr {
            model,
            data,
            batch,
            repeat,
            python,
        } => bench_gmr(&model, &data, &batch, repeat, python.as_deref()),
        BenchCommand::Conflict {
            vehicles,
            samples,
            rounds,
            seed,
            json,
        } => bench_conflict(&vehicles, samples, rounds, seed, json.as_deref()),
    }
}

fn bench_conflict(
    vehicles: &[usize],
    samples: usize,
    rounds: usize,
    seed: u64,
    json: Option<&Path>,
) -> Result<()> {
    println!(
        "conflict stage, {samples} samples a prediction, median of {rounds} rounds (every vehicle updated once a round), grid beside all pairs in one run\n"
    );
    println!(
        "| layout | vehicles | index | µs a vehicle update | pairs judged/s | cores | pairs judged | culled | messages | all pairs ÷ grid |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let f = touchdown::bench::conflict::run(
        vehicles,
        &[("dense 300 m", 300.0), ("sparse 20 km", 20_000.0)],
        samples,
        rounds,
        seed,
    );
    for pair in f.chunks(2) {
        let ratio = pair[1].us_per_update / pair[0].us_per_update;
        for (i, r) in pair.iter().enumerate() {
            println!(
                "| {} | {} | {} | {:.1} | {:.0} | {:.2} | {} | {} | {} | {} |",
                r.layout,
                r.vehicles,
                r.index,
                r.us_per_update,
                r.pairs_per_s,
                r.cores,
                r.judged,
                r.culled,
                r.messages,
                if i == 0 {
                    format!("{ratio:.1}")
                } else {
                    String::new()
                }
            );
        }
    }
    if let Some(j) = json {
        std::fs::write(j, serde_json::to_string_pretty(&f)?)?;
    }
    Ok(())
}

fn bench_soak(b: touchdown::bench::soak::SoakBench, json: Option<&Path>) -> Result<()> {
    anyhow::ensure!(
        b.root.join("models/gmr-linear/gmr.json").exists(),
        "run it from the repository (models/gmr-linear is read from there)"
    );
    let (vehicles, rate, minutes, every) = (b.vehicles, b.rate, b.minutes, b.kill_every);
    let r = touchdown::bench::soak::run(&b)?;
    println!(
        "soak: simulate at {vehicles} vehicles ({rate} fixes/s each) -> window -> cv, gmr -> parquet, each its own process through a router, a slow application attached, a stage SIGKILLed and restarted every {every} s; {minutes} min, {:.0} s with the drain\n",
        r.seconds
    );
    println!(
        "positions: sent {}, in Parquet {}; windows {}; the application was given {} predictions",
        r.sent_positions, r.kept_positions, r.windows, r.client_received
    );
    println!(
        "\n| table | rows | streams | runs | missing by sequence gap | gaps | duplicates |\n|---|---|---|---|---|---|---|"
    );
    for l in &r.losses {
        println!(
            "| {} | {} | {} | {} | {} | {} | {} |",
            l.table, l.rows, l.streams, l.runs, l.missing, l.gaps, l.duplicates
        );
    }
    println!("\n| model | predictions | windows unanswered |\n|---|---|---|");
    for (m, n, u) in &r.models {
        println!("| {m} | {n} | {u} |");
    }
    println!("\n| kill at s | stage | produced again after s |\n|---|---|---|");
    for k in &r.kills {
        println!(
            "| {:.0} | {} | {} |",
            k.at_s,
            k.stage,
            k.back_after_s.map_or("-".into(), |s| format!("{s:.2}"))
        );
    }
    println!("\n| minute | model | predictions | p50 ms | p99 ms |\n|---|---|---|---|---|");
    for m in &r.latency {
        println!(
            "| {} | {} | {} | {:.2} | {:.2} |",
            m.minute, m.model, m.predictions, m.p50_ms, m.p99_ms
        );
    }
    println!(
        "\n| process | lived s | RSS 2 min in MB | last MB | peak MB | growth 2 min in -> end |\n|---|---|---|---|---|---|"
    );
    for m in &r.memory {
        println!(
            "| {} | {:.0}-{:.0} | {} | {:.1} | {:.1} | {} |",
            m.process,
            m.started_s,
            m.ended_s,
            m.at_2min_kb
                .map_or("-".into(), |k| format!("{:.1}", k as f64 / 1024.0)),
            m.last_kb as f64 / 1024.0,
            m.peak_kb as f64 / 1024.0,
            m.growth_pct.map_or("-".into(), |g| format!("{g:+.1}%"))
        );
    }
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(&r)?)?;
    }
    Ok(())
}

fn bench_slow_client(
    pipeline: &Path,
    speed: f64,
    delay_ms: f64,
    cases: &[touchdown::bench::slow_client::Case],
    bin: Option<std::path::PathBuf>,
    out: std::path::PathBuf,
    json: Option<&Path>,
) -> Result<()> {
    use touchdown::bench::slow_client::{SlowClientBench, run};
    use touchdown::pipeline::{Pipeline, Role};
    anyhow::ensure!(
        delay_ms >= 0.0 && delay_ms.is_finite(),
        "--delay-ms must be >= 0"
    );
    let p = Pipeline::load(pipeline, &[])?;
    let sink = p
        .components
        .iter()
        .find(|e| e.role == Role::Sink && e.type_name == "parquet")
        .with_context(|| format!("{} has no parquet sink", pipeline.display()))?;
    let b = SlowClientBench {
        exe: match bin {
            Some(b) => b,
            None => std::env::current_exe()?,
        },
        pipeline: pipeline.to_path_buf(),
        site: p.site.clone(),
        sink: sink.id.clone(),
        speed,
        delay: std::time::Duration::from_secs_f64(delay_ms / 1000.0),
        out,
    };
    let results = run(&b, cases)?;
    println!(
        "{} at replay.speed={speed}, an application on touchdown/{}/prediction/** (slow: {delay_ms} ms a sample; stuck: never returns); latency = predicted_ns - window_created_ns from Parquet\n",
        pipeline.display(),
        p.site
    );
    println!(
        "| application | model | predictions | p50 ms | p99 ms | max ms | client got | pipeline s |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for r in &results {
        for l in &r.latency {
            println!(
                "| {:?} | {} | {} | {:.2} | {:.2} | {:.2} | {} | {:.1} |",
                r.case,
                l.model,
                l.predictions,
                l.p50_ms,
                l.p99_ms,
                l.max_ms,
                r.client_received.map_or("-".to_string(), |n| n.to_string()),
                r.seconds
            );
        }
    }
    if let Some(first) = results.first() {
        println!("\nrows in every case: {:?}", first.rows);
    }
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(&results)?)?;
    }
    Ok(())
}

fn bench_hop(b: touchdown::bench::hop::HopBench, json: Option<&Path>) -> Result<()> {
    use touchdown::bench::hop::{HopPath, run};
    let rows = run(&b)?;
    println!(
        "one hop between two processes on one host: latency = receive time - the send time stamped in the message; {} s a load at {} windows/s a vehicle, raw then touchdown, each a publisher process of its own\n",
        b.seconds, b.hz
    );
    println!(
        "| transport | vehicles | path | sent | received | median µs | p99 µs | max µs | median ÷ raw | p99 ÷ raw |\n|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in &rows {
        let raw = rows.iter().find(|o| {
            o.transport == r.transport && o.vehicles == r.vehicles && o.path == HopPath::Raw
        });
        let (m, p) = raw.map_or((f64::NAN, f64::NAN), |o| {
            (r.median_us / o.median_us, r.p99_us / o.p99_us)
        });
        println!(
            "| {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.1} | {m:.2} | {p:.2} |",
            serde_json::to_value(r.transport)?.as_str().unwrap_or("?"),
            r.vehicles,
            serde_json::to_value(r.path)?.as_str().unwrap_or("?"),
            r.sent,
            r.received,
            r.median_us,
            r.p99_us,
            r.max_us,
        );
    }
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}

fn bench_bus(b: touchdown::bench::bus::BusBench, json: Option<&Path>) -> Result<()> {
    use touchdown::bench::bus::run;
    let (seconds, idle, flood, buffer) = (b.seconds, b.idle_seconds, b.flood, b.buffer);
    let links = b.links.clone();
    let rows = run(&b)?;
    println!(
        "window -> cv stage (its own process) -> prediction, one host; latency = receive time - window created_ns; {seconds} s a load, idle {idle} s, flood {flood} windows, buffer {buffer}\n"
    );
    println!(
        "| link | phase | windows/s target | sent | received | achieved /s | median µs | p99 µs | max µs | stage CPU (cores) | client CPU (cores) | router CPU (cores) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let num = |v: f64, d: usize| {
        if v.is_finite() {
            format!("{v:.d$}")
        } else {
            "-".into()
        }
    };
    for r in &rows {
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.4} | {} | {} |",
            r.transport,
            r.phase,
            if r.target_hz.is_finite() {
                num(r.target_hz, 0)
            } else {
                "max".into()
            },
            r.sent,
            r.received,
            num(r.achieved_hz, 0),
            num(r.median_us, 0),
            num(r.p99_us, 0),
            num(r.max_us, 0),
            r.stage_cpu,
            num(r.client_cpu, 3),
            num(r.router_cpu, 3),
        );
    }
    let by = |t: &str, phase: &str| {
        rows.iter()
            .find(|r| r.transport == t && r.phase == phase)
            .cloned()
    };
    // Each link against the one before it in the list (zenoh / iceoryx2, router / peer, TLS / TCP).
    for pair in links.windows(2) {
        let (base, other) = (pair[0].name(), pair[1].name());
        println!("\n{other} / {base}, same phase:\n");
        println!(
            "| phase | median latency | p99 latency | achieved rate | stage CPU | client CPU |"
        );
        println!("|---|---|---|---|---|---|");
        for r in rows.iter().filter(|r| r.transport == base) {
            if let Some(z) = by(other, &r.phase) {
                println!(
                    "| {} | {} | {} | {} | {} | {} |",
                    r.phase,
                    num(z.median_us / r.median_us, 2),
                    num(z.p99_us / r.p99_us, 2),
                    num(z.achieved_hz / r.achieved_hz, 2),
                    num(z.stage_cpu / r.stage_cpu, 2),
                    num(z.client_cpu / r.client_cpu, 2),
                );
            }
        }
    }
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}

fn bench_pipeline(
    pipeline: &Path,
    repeat: usize,
    out: &Path,
    against: &[String],
    variants: &[String],
    json: Option<&Path>,
    args: &PipelineArgs,
) -> Result<()> {
    use touchdown::bench::pipeline::Build;
    if repeat == 0 {
        bail!("--repeat must be >= 1");
    }
    let this = std::env::current_exe()?;
    let mut builds = vec![Build {
        name: "this".into(),
        exe: this.clone(),
        sets: Vec::new(),
    }];
    let taken = |builds: &[Build], name: &str| {
        name.is_empty() || name == "this" || builds.iter().any(|b| b.name == name)
    };
    for v in variants {
        let Some((name, set)) = v.split_once('=') else {
            bail!("--variant {v:?}: expected NAME=ID.KEY=VALUE");
        };
        if taken(&builds, name) {
            bail!("--variant {v:?}: name it something other than `this` and the others");
        }
        builds.push(Build {
            name: name.into(),
            exe: this.clone(),
            sets: vec![set.to_string()],
        });
    }
    for a in against {
        let Some((name, path)) = a.split_once('=') else {
            bail!("--against {a:?}: expected NAME=PATH");
        };
        if taken(&builds, name) {
            bail!("--against {a:?}: name it something other than `this` and the others");
        }
        let exe = std::path::PathBuf::from(path);
        if !exe.is_file() {
            bail!("--against {a:?}: {path} is not a file");
        }
        builds.push(Build {
            name: name.into(),
            exe,
            sets: Vec::new(),
        });
    }
    let runs = touchdown::bench::pipeline::bench_pipeline(
        pipeline,
        &overrides(args),
        out,
        repeat,
        &builds,
    )?;
    println!(
        "{} as its own `touchdown run` process per run (wall from spawn to exit), builds interleaved\n",
        pipeline.display()
    );
    println!(
        "| build | run | positions | windows | seconds | positions/s | windows/s | cores | peak RSS (MiB) |\n|---|---|---|---|---|---|---|---|---|"
    );
    for r in &runs {
        println!(
            "| {} | {} | {} | {} | {:.2} | {:.0} | {:.0} | {:.2} | {:.0} |",
            r.build,
            r.run + 1,
            r.positions,
            r.windows,
            r.seconds,
            r.positions_per_sec,
            r.windows_per_sec,
            r.cores,
            r.max_rss_mib
        );
    }
    println!(
        "\n| build | median positions/s | median windows/s | median cores | median peak RSS (MiB) | windows/s ÷ this |\n|---|---|---|---|---|---|"
    );
    let of = |b: &str, f: fn(&touchdown::bench::pipeline::BenchRun) -> f64| -> f64 {
        median(
            &runs
                .iter()
                .filter(|r| r.build == b)
                .map(f)
                .collect::<Vec<_>>(),
        )
    };
    let this = of("this", |r| r.windows_per_sec);
    for b in &builds {
        let w = of(&b.name, |r| r.windows_per_sec);
        println!(
            "| {} | {:.0} | {:.0} | {:.2} | {:.0} | {:.2} |",
            b.name,
            of(&b.name, |r| r.positions_per_sec),
            w,
            of(&b.name, |r| r.cores),
            of(&b.name, |r| r.max_rss_mib),
            w / this
        );
    }
    if let Some(j) = json {
        std::fs::write(j, serde_json::to_string_pretty(&runs)?)?;
    }
    Ok(())
}

/// Runs a measuring script of tests/peers with `args`; its stdout is one JSON object.
fn run_peer(python: &Path, script: &str, args: &[std::ffi::OsString]) -> Result<serde_json::Value> {
    let script = touchdown::core::locate::find(&Path::new("tests/peers").join(script))
        .map_err(|looked| anyhow::anyhow!("peer script not found (looked at {looked:?})"))?;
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

fn bench_gmr(
    model_path: &Path,
    data: &Path,
    batches: &[usize],
    repeat: usize,
    python: Option<&Path>,
) -> Result<()> {
    let model = GmrModel::load(model_path)?;
    let trajs = touchdown::formats::window_file::read_windows(data)?;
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
        let n = run_length(b);
        let inputs: Vec<_> = (0..n).map(|i| obs[i % obs.len()]).collect();
        let per_window = median_per_item(repeat, n, || {
            if b == 1 {
                for o in &inputs {
                    std::hint::black_box(model.predict(o));
                }
            } else {
                for chunk in inputs.chunks(b) {
                    std::hint::black_box(model.predict_batch(chunk));
                }
            }
            Ok::<_, std::convert::Infallible>(())
        })?;
        rows.push((b, per_window));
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

fn bench_gan(
    dir: &Path,
    data: &Path,
    k: usize,
    batches: &[usize],
    repeat: usize,
    python: Option<&Path>,
) -> Result<()> {
    let mut g = touchdown::predict::gan::Generator::open(dir, 1)?;
    let trajs = touchdown::formats::window_file::read_windows(data)?;
    let obs: Vec<_> = trajs.iter().map(|t| split(t).0).collect();
    if obs.is_empty() || repeat == 0 || k == 0 || batches.contains(&0) {
        bail!("need windows, --samples >= 1, --repeat >= 1 and batch sizes >= 1");
    }
    let mut rows = Vec::new();
    for &b in batches {
        let n = run_length(b);
        let inputs: Vec<_> = (0..n).map(|i| obs[i % obs.len()]).collect();
        let z: Vec<f32> = (0..n)
            .flat_map(|i| {
                touchdown::predict::gan::window_noise(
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
        let per_window = median_per_item(repeat, n, || {
            for (c, chunk) in inputs.chunks(b).enumerate() {
                std::hint::black_box(g.predict(
                    chunk,
                    &z[c * b * per..(c * b + chunk.len()) * per],
                    k,
                )?);
            }
            Ok::<_, touchdown::predict::onnx::OnnxError>(())
        })?;
        rows.push((b, per_window));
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
        touchdown::core::sampling::Design::Antithetic,
        touchdown::core::sampling::Design::Lhs,
    ] {
        // As the stage draws it: appended to one batch buffer.
        let mut buf: Vec<f32> = Vec::with_capacity(1024 * k * g.noise_dim);
        let per_window = median_per_item(repeat, 1024, || {
            buf.clear();
            for i in 0..1024u64 {
                touchdown::predict::gan::window_noise_into(
                    &mut buf,
                    0,
                    "bench",
                    i,
                    k,
                    g.noise_dim,
                    design,
                );
            }
            std::hint::black_box(&buf);
            Ok::<_, std::convert::Infallible>(())
        })?;
        noise.push(format!("{design:?} {:.1} µs", per_window * 1e6));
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
fn bench_score(dir: &Path, data: &Path, batches: &[usize], repeat: usize) -> Result<()> {
    let mut d = touchdown::predict::gan::Discriminator::open(dir)?;
    let trajs = touchdown::formats::window_file::read_windows(data)?;
    if trajs.is_empty() || repeat == 0 || batches.contains(&0) {
        bail!("need windows, --repeat >= 1 and batch sizes >= 1");
    }
    // Four futures a window: the truth, constant velocity, and the two again (the cost depends
    // only on how many trajectories there are).
    let pairs: Vec<_> = trajs
        .iter()
        .map(|t| {
            let (obs, fut) = split(t);
            (obs, fut, touchdown::predict::cv::predict(&obs, 1))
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
        let n = run_length(b);
        let windows: Vec<_> = (0..n).map(|i| &pairs[i % pairs.len()]).collect();
        let m = median_per_item(repeat, n, || {
            for chunk in windows.chunks(b) {
                let four = chunk
                    .iter()
                    .flat_map(|(o, f, c)| [(o, f), (o, c), (o, f), (o, c)])
                    .collect::<Vec<_>>();
                std::hint::black_box(d.score(four.into_iter())?);
            }
            Ok::<_, touchdown::predict::onnx::OnnxError>(())
        })?;
        println!("| {b} | {} | {:.1} | {:.0} |", 4 * b, m * 1e6, 1.0 / m);
    }
    Ok(())
}

/// The GAN generator in f32 beside its int8 decoder: each round times both once, in turn, so
/// the machine's drift falls on both alike; medians over the rounds.
fn bench_precision(dir: &Path, data: &Path, k: usize, b: usize, repeat: usize) -> Result<()> {
    use touchdown::predict::gan::{Generator, window_noise};
    use touchdown::predict::precision::Precision;
    let trajs = touchdown::formats::window_file::read_windows(data)?;
    if trajs.is_empty() || repeat == 0 || k == 0 || b == 0 {
        bail!("need windows, --samples, --batch and --repeat >= 1");
    }
    let mut gens = [Precision::F32, Precision::Int8]
        .iter()
        .map(|p| Generator::open_in(dir, 1, *p))
        .collect::<Result<Vec<_>, _>>()?;
    let n = run_length(b);
    let obs: Vec<_> = (0..n).map(|i| split(&trajs[i % trajs.len()]).0).collect();
    let d = gens[0].noise_dim;
    let z: Vec<f32> = (0..n)
        .flat_map(|i| window_noise(0, "bench", i as u64, k, d, Default::default()))
        .collect();
    let per = k * d;
    // Seconds a window, one entry a round, per precision.
    let mut t = [Vec::new(), Vec::new()];
    for _ in 0..repeat {
        for (i, g) in gens.iter_mut().enumerate() {
            let start = std::time::Instant::now();
            for (c, chunk) in obs.chunks(b).enumerate() {
                let zc = &z[c * b * per..(c * b + chunk.len()) * per];
                std::hint::black_box(g.predict(chunk, zc, k)?);
            }
            t[i].push(start.elapsed().as_secs_f64() / n as f64);
        }
    }
    let (f, q) = (median(&t[0]), median(&t[1]));
    println!(
        "{}: the generator (K = {k}), f32 beside the int8 decoder, one thread, batches of {b} windows, median of {repeat} interleaved rounds of {n} windows.\n",
        dir.display()
    );
    println!("| f32: µs a window | int8: µs a window | int8 ÷ f32 |\n|---|---|---|");
    println!("| {:.1} | {:.1} | {:.2} |", f * 1e6, q * 1e6, q / f);
    Ok(())
}

/// The mavlink source on loopback: each rate `repeat` times, medians side by side.
fn bench_mavlink(rates: &[f64], seconds: f64, aircraft: u32, repeat: usize) -> Result<()> {
    use touchdown::bench::mavlink::run_once;
    use touchdown::bench::median;
    if aircraft == 0 || repeat == 0 || seconds.is_nan() || seconds <= 0.0 {
        anyhow::bail!("--aircraft, --repeat and --seconds must be > 0");
    }
    println!(
        "mavlink source, loopback UDP, {aircraft} aircraft, {seconds} s a run, median of {repeat} runs (runs interleaved across rates)"
    );
    let mut rows: Vec<Vec<touchdown::bench::mavlink::MavlinkBenchRow>> =
        vec![Vec::new(); rates.len()];
    for _ in 0..repeat {
        for (i, r) in rates.iter().enumerate() {
            rows[i].push(run_once(*r, seconds, aircraft)?);
        }
    }
    println!(
        "| target /s | sent /s | published | lost (max of runs) | lost % | source CPU (core) | CPU µs/position |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (r, runs) in rates.iter().zip(&rows) {
        let m = |f: &dyn Fn(&touchdown::bench::mavlink::MavlinkBenchRow) -> f64| {
            median(&runs.iter().map(f).collect::<Vec<f64>>())
        };
        let lost_max = runs.iter().map(|x| x.lost).max().unwrap_or(0);
        println!(
            "| {r:.0} | {:.0} | {:.0} | {} | {:.3} | {:.3} | {:.2} |",
            m(&|x| x.send_hz),
            m(&|x| x.published as f64),
            lost_max,
            m(&|x| 100.0 * x.lost as f64 / x.sent.max(1) as f64),
            m(&|x| x.cpu_core_fraction),
            m(&|x| x.cpu_us_per_position),
        );
    }
    Ok(())
}
