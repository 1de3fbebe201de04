//! The arguments of every verb (clap), and the pipeline loading that `run`, `stage`, `check`
//! and `bench pipeline` share.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Parser, Subcommand};

use touchdown::analysis::report::render::Format;
use touchdown::pipeline::{Override, Pipeline};

#[derive(Debug, Parser)]
#[command(
    name = "touchdown",
    version,
    about = "Landing-trajectory prediction for UAS, streaming over zenoh"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// How models that draw samples draw them: one place for the seed and the design, and their
/// defaults.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct NoiseArgs {
    /// Seed of the random draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// How a window's K noise rows (GAN) or rollouts (process) depend on each other.
    #[arg(long, value_enum, default_value = "lhs")]
    pub noise: touchdown::core::sampling::Design,
}

/// Raw flights resampled into windows as the window stage does.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct ResampleArgs {
    /// The window stage's max_gap (s): a longer gap between fixes starts a new track.
    #[arg(long, default_value_t = touchdown::predict::windower::DEFAULT_MAX_GAP)]
    pub max_gap: f64,
}

/// Options that change a pipeline file as it is loaded.
#[derive(Debug, Clone, clap::Args)]
pub struct PipelineArgs {
    /// Override one value: ID.KEY=VALUE (a component), bus.KEY=VALUE or site=VALUE. Repeatable.
    #[arg(long = "set", value_name = "K=V")]
    pub set: Vec<Override>,
    /// Listen on this zenoh endpoint instead of the file's bus.listen (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Do not listen at all (overrides bus.listen).
    #[arg(long, conflicts_with = "listen")]
    pub no_listen: bool,
    /// Connect to this zenoh endpoint (repeatable), added to the file's bus.connect.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// The router a placed host's processes connect to, instead of its `[hosts.<name>] router`
    /// (repeatable), e.g. tls/10.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub router: Vec<String>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run every component of a pipeline in this process, or one host's share of it.
    Run {
        pipeline: PathBuf,
        /// Only the components of this host (`[hosts.<name>]`), with its bus: a client of its
        /// router, as the host.
        #[arg(long)]
        host: Option<String>,
        #[command(flatten)]
        args: PipelineArgs,
        /// Also write the components' counters as JSON to this file.
        #[arg(long, value_name = "FILE")]
        summary_json: Option<PathBuf>,
    },
    /// Run one component of a pipeline, connected to the others over zenoh.
    Stage {
        /// Component id in the pipeline file.
        id: String,
        #[arg(long)]
        pipeline: PathBuf,
        #[command(flatten)]
        args: PipelineArgs,
        #[arg(long, value_name = "FILE")]
        summary_json: Option<PathBuf>,
    },
    /// Check a pipeline file and list every problem with its location.
    Check {
        pipeline: PathBuf,
        #[command(flatten)]
        args: PipelineArgs,
    },
    /// Convert the journals a killed Parquet sink left under DIR into their Parquet files (a
    /// sink does this for its own when it starts; run it while no sink writes to DIR).
    Recover { dir: PathBuf },
    /// Write the JSON Schemas of every Parquet table and wire message, generated from the
    /// message types, into DIR (`schemas/` of the repository is this output).
    Schemas {
        #[arg(default_value = "schemas")]
        dir: PathBuf,
        /// Write nothing: list the files of DIR that differ from the generated ones, and fail
        /// if any does.
        #[arg(long)]
        check: bool,
    },
    /// Per-model, per-point displacement error from a Parquet sink's directory.
    Report {
        dir: PathBuf,
        #[arg(long, value_enum, default_value = "markdown")]
        format: Format,
        /// Draw error against horizon and example tracks into this PNG.
        #[arg(long, value_name = "FILE.png")]
        plot: Option<PathBuf>,
        /// Example tracks in the plot.
        #[arg(long, default_value_t = 6)]
        examples: usize,
    },
    /// Per-point displacement error of models on the paper's window files (traj_id,step,x,y,z).
    Eval(EvalArgs),
    /// Surprise alerts measured: false alarms on held-out normal flights, and detection and delay
    /// on the same flights perturbed (gust, aborted landing, stuck or jumping sensor), per score.
    Alerts(AlertsArgs),
    /// Fit models.
    Fit {
        #[command(subcommand)]
        what: FitCommand,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Flight-log utilities.
    Flights {
        #[command(subcommand)]
        what: FlightsCommand,
    },
    /// Conflict alerts against a known truth.
    Conflicts {
        #[command(subcommand)]
        what: ConflictsCommand,
    },
    /// Play recorded flights as live MAVLink aircraft over UDP (one system id per flight).
    Mavsim(MavsimArgs),
    /// The wiring monitor: every vehicle arriving on a site and every component's counters.
    Watch(WatchArgs),
    /// A zenoh router in this process, from a standard zenoh JSON5 config (`zenohd -c FILE`
    /// loads the same file), until SIGINT/SIGTERM.
    Router {
        #[arg(long, value_name = "FILE", default_value = "ops/zenoh/router.json5")]
        config: PathBuf,
        /// Listen on this endpoint instead of the file's (repeatable).
        #[arg(long, value_name = "EP")]
        listen: Vec<String>,
    },
}

#[derive(Debug, clap::Args)]
pub struct WatchArgs {
    /// A pipeline file: its site, and its `[bus] listen` endpoints to connect to.
    pub pipeline: Option<PathBuf>,
    /// Site to watch (instead of, or overriding, the pipeline's).
    #[arg(long)]
    pub site: Option<String>,
    /// zenoh endpoints to connect to (instead of the pipeline's listen endpoints).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Connect as a zenoh client (to a router) instead of a peer (implied by a pipeline whose
    /// processes are clients).
    #[arg(long)]
    pub client: bool,
    /// Certificates and passwords (`ops/zenoh/make-certs`' directory), instead of the pipeline's `bus.certs`.
    #[arg(long, value_name = "DIR")]
    pub certs: Option<PathBuf>,
    /// Whose certificate and password to use: a host's name, or an application's user.
    #[arg(long = "as", value_name = "NAME")]
    pub identity: Option<String>,
    /// Print one snapshot after `--wait` seconds and exit.
    #[arg(long)]
    pub once: bool,
    #[arg(long, value_enum, default_value = "text")]
    pub format: WatchFormat,
    /// Seconds to listen before the snapshot of `--once`.
    #[arg(long, default_value_t = 3.0)]
    pub wait: f64,
    /// Seconds between refreshes.
    #[arg(long, default_value_t = 1.0)]
    pub interval: f64,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum WatchFormat {
    Text,
    Json,
}

#[derive(Debug, clap::Args)]
pub struct MavsimArgs {
    /// Flight log(s), `flight_id,t,x,y,z` (CSV or Parquet), site ENU metres.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// Where to send, HOST:PORT (the `mavlink` source's udpin address).
    #[arg(long, default_value = "127.0.0.1:14550")]
    pub to: std::net::SocketAddr,
    /// Flights to play (all if empty).
    #[arg(long, value_delimiter = ',')]
    pub flights: Vec<String>,
    /// MAVLink protocol version.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub mavlink: u8,
    /// Position message: `local` (LOCAL_POSITION_NED) or `global` (GLOBAL_POSITION_INT).
    #[arg(long, value_enum, default_value = "local")]
    pub message: MavsimMessage,
    /// Site origin for `global`: LAT,LON,ALT (degrees, degrees, metres).
    #[arg(long, value_delimiter = ',', num_args = 3)]
    pub origin: Vec<f64>,
    /// Real-time factor; 0 sends as fast as the socket takes them.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// System id of the first flight; the others follow.
    #[arg(long, default_value_t = 1)]
    pub first_sysid: u32,
    /// Also write what is sent as a `.tlog`.
    #[arg(long, value_name = "FILE")]
    pub tlog: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum MavsimMessage {
    Local,
    Global,
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Window files, e.g. ../shared/data/vertical/val.csv. Repeatable.
    #[arg(long = "data", required = true)]
    pub data: Vec<PathBuf>,
    /// Models to evaluate.
    #[arg(long = "model", value_enum, default_values_t = vec![EvalModel::Cv])]
    pub models: Vec<EvalModel>,
    /// Steps the constant-velocity velocity is averaged over.
    #[arg(long, default_value_t = 1)]
    pub cv_history: usize,
    /// GMR model file, for --model gmr. Repeatable: the first is column `gmr` (the base of the
    /// paired differences), each further one a column `gmr <its version>`, so two fits can be
    /// compared on the same trajectories.
    #[arg(long)]
    pub gmr_model: Vec<PathBuf>,
    /// GAN model directory, for --model gan.
    #[arg(long)]
    pub gan_model: Option<PathBuf>,
    /// The GAN generator's precision: the exported `f32` networks or the `int8` decoder.
    #[arg(long, value_enum, default_value_t = touchdown::predict::precision::Precision::F32)]
    pub precision: touchdown::predict::precision::Precision,
    /// Noise samples per trajectory (GAN, process); the point prediction is their mean.
    #[arg(long, default_value_t = 20)]
    pub samples: usize,
    /// Samples per trajectory for a second spread measurement (0: none), where the spread
    /// statistic's small-sample bias is small.
    #[arg(long, default_value_t = 500)]
    pub spread_samples: usize,
    #[command(flatten)]
    pub noise: NoiseArgs,
    /// Rollouts per trajectory for --model floor.
    #[arg(long, default_value_t = 2000)]
    pub floor_samples: usize,
    /// Print the paper's Table 1 columns (GAN, GMR) beside ours.
    #[arg(long)]
    pub paper: bool,
    #[arg(long, value_enum, default_value = "markdown")]
    pub format: Format,
    /// Also write the evaluation as `--format json` prints it (the measured models, without
    /// the `--paper` columns) to FILE, from the same run: one --data only.
    #[arg(long, value_name = "FILE")]
    pub json: Option<std::path::PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalModel {
    Cv,
    Gmr,
    Gan,
    /// The simulated sets' own generating process (vertical, linear): the floor and the
    /// calibrated spread any sampler is judged against.
    Process,
    /// The best point prediction on a simulated set: the geometric median of many rollouts of
    /// its process (`--floor-samples`, drawn with the `--noise` design).
    Floor,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ConventionArg {
    Absolute,
    Relative,
    /// Fit both and keep the better on validation.
    Both,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RegKindArg {
    PerDimension,
    Isotropic,
    /// Try both grids and keep the best on validation.
    Both,
}

#[derive(Debug, Subcommand)]
pub enum FitCommand {
    /// A GAN's per-step spread gains (spread.json), fitted so that each step's 90% region
    /// covers 90% on flights the GAN was not fitted on; prints coverage before and after.
    Spread(SpreadArgs),
    /// A GAN's surprise references (surprise.json): both scores on normal training flights.
    Surprise(SurpriseArgs),
    /// Gaussian Mixture Regression by EM (full covariances, k-means++ start, restarts).
    Gmr {
        /// Window files (traj_id,step,x,y,z) or raw flight logs (flight_id,t,x,y,z; CSV or
        /// Parquet), not mixed. Repeatable.
        #[arg(long = "data", required = true)]
        data: Vec<PathBuf>,
        /// For window files: windows_index.csv, to label windows by their raw flight.
        #[arg(long)]
        index: Option<PathBuf>,
        /// Seconds per step. Required for raw flights (resampled at it, as the window stage
        /// does); for window files, the step they were sampled at, if they were.
        #[arg(long)]
        dt: Option<f64>,
        #[command(flatten)]
        resample: ResampleArgs,
        /// For raw flights: keep every N-th trajectory of a flight (neighbours are near-duplicates).
        #[arg(long, default_value_t = 1)]
        stride: usize,
        /// Raw flights to leave out (e.g. the demo's), comma-separated.
        #[arg(long, value_delimiter = ',')]
        exclude_flights: Vec<String>,
        /// Number of components; comma-separated numbers are all tried and the best on
        /// validation kept; `auto` tries 1, 2, 4, 8, 12, 16, 24 and 32 (at most one per 50
        /// training trajectories).
        #[arg(long, default_value = "auto")]
        components: String,
        #[arg(long, value_enum, default_value = "both")]
        convention: ConventionArg,
        #[arg(long, default_value_t = 3)]
        restarts: usize,
        #[arg(long, default_value_t = 300)]
        max_iter: usize,
        /// Which covariance regularisations to try: `per-dimension` (`--reg`), `isotropic`
        /// (`--reg-isotropic`) or both grids.
        #[arg(long, value_enum, default_value = "both")]
        reg_kind: RegKindArg,
        /// Per-dimension regularisation: this share of each dimension's own variance is added
        /// to it. Comma-separated values are all tried and the best on validation kept; the
        /// grid is extended a decade past an edge the best lands on.
        #[arg(long, value_delimiter = ',', default_value = "1e-4,1e-3,1e-2,1e-1,1")]
        reg: Vec<f64>,
        /// Isotropic regularisation: this share of the mean variance over dimensions is added
        /// to every dimension alike (one amount in m², as scikit-learn's reg_covar). Tried and
        /// extended as `--reg`.
        #[arg(long, value_delimiter = ',', default_value = "1e-5,1e-4,1e-3,1e-2")]
        reg_isotropic: Vec<f64>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Share of flights held out for validation.
        #[arg(long, default_value_t = 0.2)]
        val_fraction: f64,
        #[arg(long, default_value = "site-enu")]
        frame: String,
        /// Output directory; the model is written to DIR/gmr.json.
        #[arg(long)]
        out: PathBuf,
        /// Model name (default: the output directory's name).
        #[arg(long)]
        name: Option<String>,
    },
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The conflict stage's cost with its spatial grid beside all pairs, on simulated fleets
    /// dense (a 300-m square, a busy vertiport) and sparse (20 km, a city): µs a vehicle
    /// update, pairs judged a second, cores.
    Conflict {
        #[arg(long, value_delimiter = ',', default_value = "10,100,1000")]
        vehicles: Vec<usize>,
        /// Samples a prediction (K; pairs of vehicles judge K×K sample pairs).
        #[arg(long, default_value_t = 20)]
        samples: usize,
        /// Timed rounds (every vehicle updated once a round), after one untimed.
        #[arg(long, default_value_t = 5)]
        rounds: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Window-to-prediction latency between two processes on one host (a real cv stage
    /// process), iceoryx2 beside zenoh in one run: idle CPU of the waiting stage, each paced
    /// load (vehicles windowing at 10 Hz), and a flood (the largest rate without loss).
    Bus {
        /// Paced loads, in vehicles (each 10 windows/s).
        #[arg(long, value_delimiter = ',', default_value = "100,1000")]
        vehicles: Vec<u32>,
        /// Seconds of each paced load.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Seconds the stage waits idle, for its CPU.
        #[arg(long, default_value_t = 10.0)]
        idle: f64,
        /// Windows of the flood.
        #[arg(long, default_value_t = 100_000)]
        flood: u64,
        /// iceoryx2 subscriber buffer (and the stage's queue), samples.
        #[arg(long, default_value_t = 64)]
        buffer: usize,
        /// The links to measure, in order; each is compared with the one before it.
        #[arg(
            long,
            value_enum,
            value_delimiter = ',',
            default_value = "iceoryx2,zenoh,zenoh-router,zenoh-router-tls"
        )]
        links: Vec<touchdown::bench::bus::Link>,
        /// Where the generated pipelines and the stage's logs go.
        #[arg(long, default_value = "out/bench-bus")]
        out: PathBuf,
        /// The script that makes the TLS link's test certificates (the checkout's, by default).
        #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/ops/zenoh/make-certs"))]
        make_certs: PathBuf,
        /// Also write the rows as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// One bus hop between two processes on one host, touchdown's beside the transport's own
    /// minimal publish/subscribe loop in the same run (iceoryx2, and zenoh peers over TCP on
    /// loopback): median, p99 and max µs at each load (vehicles × 10 windows/s) and the ratio.
    Hop {
        /// Loads, in vehicles (each --hz windows a second, paced evenly).
        #[arg(long, value_delimiter = ',', default_value = "100,1000")]
        vehicles: Vec<u32>,
        /// Seconds of each load.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Windows a second per vehicle.
        #[arg(long, default_value_t = 10.0)]
        hz: f64,
        #[arg(
            long,
            value_enum,
            value_delimiter = ',',
            default_value = "iceoryx2,zenoh"
        )]
        transports: Vec<touchdown::bench::hop::HopTransport>,
        /// Also write the rows as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// The publishing process of `bench hop` (started by it).
    #[command(hide = true)]
    HopPeer {
        #[arg(long, value_enum)]
        transport: touchdown::bench::hop::HopTransport,
        #[arg(long, value_enum)]
        path: touchdown::bench::hop::HopPath,
        #[arg(long)]
        endpoint: String,
        #[arg(long)]
        site: String,
        #[arg(long)]
        rate: f64,
        #[arg(long)]
        count: u64,
    },
    /// Window-to-prediction latency of a pipeline (its Parquet rows) without an application,
    /// with one whose callback takes --delay-ms a sample, and with one whose callback never
    /// returns, side by side in one run; every case must keep the same rows.
    SlowClient {
        #[arg(long, default_value = "pipelines/demo.toml")]
        pipeline: PathBuf,
        #[arg(long, default_value_t = 4.0)]
        speed: f64,
        #[arg(long, default_value_t = 20.0)]
        delay_ms: f64,
        #[arg(
            long,
            value_enum,
            value_delimiter = ',',
            default_value = "none,slow,stuck"
        )]
        cases: Vec<touchdown::bench::slow_client::Case>,
        /// The `touchdown` that runs the pipeline (default: this one), to measure another build.
        #[arg(long)]
        bin: Option<PathBuf>,
        #[arg(long, default_value = "out/bench-slow-client")]
        out: PathBuf,
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// A long run (not part of ./ops/test): the simulator through window, cv and GMR stages and
    /// the Parquet sink, each its own process through a router, with a slow application
    /// attached and a stage killed and restarted every --kill-every seconds (seeded); counts,
    /// latency per minute, each process's memory.
    Soak {
        #[arg(long, default_value_t = 100)]
        vehicles: u32,
        /// Simulator ticks (vehicle-seconds) per second: 1 = real time.
        #[arg(long, default_value_t = 1.0)]
        rate: f64,
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        #[arg(long, default_value_t = 60.0)]
        kill_every: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The application's time per prediction.
        #[arg(long, default_value_t = 20.0)]
        delay_ms: f64,
        #[arg(long, default_value = "out/bench-soak")]
        out: PathBuf,
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Positions per second the mavlink source takes from loopback UDP, lost and CPU, at each
    /// target rate (median of --repeat runs each).
    Mavlink {
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "5000,20000,50000,100000,200000"
        )]
        rates: Vec<f64>,
        /// Seconds of sending at each rate.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        #[arg(long, default_value_t = 100)]
        aircraft: u32,
        #[arg(long, default_value_t = 3)]
        repeat: usize,
    },
    /// Positions per second of a whole in-process pipeline run (sources to Parquet).
    Pipeline {
        pipeline: PathBuf,
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// Where the sinks write (one subdirectory per build and run), relative to where the
        /// benchmark runs.
        #[arg(long, default_value = "out/bench")]
        out: PathBuf,
        /// Another build to measure beside this one, as `NAME=PATH` (e.g. `main=/tmp/touchdown`),
        /// its runs interleaved with this build's. Repeatable.
        #[arg(long = "against")]
        against: Vec<String>,
        /// This build once more with one setting of its own, as `NAME=ID.KEY=VALUE` (e.g.
        /// `int8=gan.precision="int8"`), its runs interleaved with the others. Repeatable.
        #[arg(long = "variant")]
        variants: Vec<String>,
        /// Also write every run's figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        #[command(flatten)]
        args: PipelineArgs,
    },
    /// GAN stage throughput: encoder once per window, decoder on K samples each, one thread,
    /// beside ONNX Runtime from Python and PyTorch eager (K full generator runs, and encoder
    /// once), with FLOPs and what ONNX Runtime's graph optimiser does.
    Gan {
        #[arg(long)]
        model: PathBuf,
        /// Window file whose observed halves are the inputs.
        #[arg(long)]
        data: PathBuf,
        #[arg(long, default_value_t = 20)]
        samples: usize,
        #[arg(long, value_delimiter = ',', default_value = "1,64,1024")]
        batch: Vec<usize>,
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// Python with onnxruntime, to measure it side by side (skipped if not given).
        #[arg(long)]
        python: Option<PathBuf>,
    },
    /// The GAN generator in f32 beside its int8 decoder, interleaved in one run, one thread:
    /// µs a window (K samples each) and the ratio.
    Precision {
        /// GAN model directory with decoder.int8.onnx beside decoder.onnx.
        #[arg(long)]
        model: PathBuf,
        /// Window file whose trajectories are the inputs.
        #[arg(long)]
        data: PathBuf,
        #[arg(long, default_value_t = 20)]
        samples: usize,
        /// Windows a batch (the gan stage's max_batch).
        #[arg(long, default_value_t = 64)]
        batch: usize,
        #[arg(long, default_value_t = 9)]
        repeat: usize,
    },
    /// Score stage model work: the discriminator on 4 trajectories a window, one thread.
    Score {
        /// GAN model directory (discriminator.onnx).
        #[arg(long)]
        model: PathBuf,
        /// Window file whose trajectories are scored.
        #[arg(long)]
        data: PathBuf,
        /// Batch sizes, in windows (the stage's max_batch is in trajectories: 4 a window).
        #[arg(long, value_delimiter = ',', default_value = "1,16,64")]
        batch: Vec<usize>,
        #[arg(long, default_value_t = 5)]
        repeat: usize,
    },
    /// GMR prediction time per window, one at a time and in batches, beside the Python `gmr`
    /// package on the same model and windows.
    Gmr {
        #[arg(long)]
        model: PathBuf,
        /// Window file whose observed halves are the inputs.
        #[arg(long)]
        data: PathBuf,
        /// Batch sizes.
        #[arg(long, value_delimiter = ',', default_value = "1,64,1024")]
        batch: Vec<usize>,
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// Python with the `gmr` package, to measure it side by side (skipped if not given).
        #[arg(long)]
        python: Option<PathBuf>,
    },
}

#[derive(Debug, Subcommand)]
pub enum ConflictsCommand {
    /// Run a conflict pipeline on a log of encounters and score each model's alerts against
    /// the truth of its recorded tracks: recall, lead time, false alerts per vehicle-hour, with
    /// standard errors over scenarios, paired against cv, and the curve over p_alert (cv: over
    /// a buffer on DTHR and ZTHR).
    Eval {
        /// The log (`touchdown flights pair`'s output); its `.scenarios.csv` beside it groups
        /// the vehicles into scenarios.
        log: PathBuf,
        #[arg(long, default_value = "pipelines/conflict.toml")]
        pipeline: PathBuf,
        /// Where the run's Parquet record goes (emptied first).
        #[arg(long, default_value = "out/conflicts-eval")]
        out: PathBuf,
        /// Score this existing record instead of running the pipeline.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Truth's time step, s.
        #[arg(long, default_value_t = 0.05)]
        truth_dt: f64,
        /// Leave out the curve (the stage re-driven over each knob).
        #[arg(long)]
        no_curve: bool,
        /// Also write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

#[derive(Debug, Subcommand)]
pub enum FlightsCommand {
    /// Copy some flights of a flight log (CSV or Parquet) into a zstd Parquet flight log.
    Extract {
        /// Flight logs to take them from. Repeatable.
        #[arg(long = "input", required = true)]
        inputs: Vec<PathBuf>,
        /// Flight ids, comma-separated.
        #[arg(long, value_delimiter = ',', required = true)]
        flights: Vec<String>,
        #[arg(long)]
        output: PathBuf,
    },
    /// List the flights of a log with their row counts and time spans.
    List { input: PathBuf },
    /// Copy a flight log with one flight perturbed from a time on (see `touchdown alerts`):
    /// a gust, an aborted landing, a stuck or a jumping sensor.
    Perturb {
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        flight: String,
        #[arg(long, value_enum)]
        kind: touchdown::analysis::perturb::Kind,
        /// Seconds after the flight's first fix.
        #[arg(long)]
        at: f64,
        /// Horizontal direction of a gust or jump, degrees from east toward north.
        #[arg(long, default_value_t = 0.0)]
        heading: f64,
        #[arg(long)]
        output: PathBuf,
    },
    /// Write a log of encounters built from recorded flights (two a scenario, each far from the
    /// others, on one log clock from 0): head-on, crossing and overtaking in turn, losses of
    /// separation and near misses in turn; and beside it a CSV of what each scenario planned and
    /// what its recorded tracks truly did.
    Pair {
        /// Flight logs to take flights from. Repeatable.
        #[arg(long = "input", required = true)]
        inputs: Vec<PathBuf>,
        /// Flights not to use, comma-separated.
        #[arg(long, value_delimiter = ',')]
        exclude_flights: Vec<String>,
        #[arg(long, default_value_t = 12)]
        count: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The pipeline whose `conflict` stage's well-clear volume plans the misses and judges
        /// the truth.
        #[arg(long, default_value = "pipelines/conflict.toml")]
        pipeline: PathBuf,
        /// Truth's time step, s.
        #[arg(long, default_value_t = 0.05)]
        truth_dt: f64,
        /// The log (Parquet); the scenarios go to the same name with `.scenarios.csv`.
        #[arg(long)]
        output: PathBuf,
    },
    /// Write a window file (traj_id,step,x,y,z) of flights drawn from a simulated set's
    /// generating process: a fresh test set as large as you like.
    Simulate {
        #[arg(long, value_enum)]
        kind: touchdown::predict::simulator::Kind,
        #[arg(long, default_value_t = 10_000)]
        count: u64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        output: PathBuf,
    },
}

/// The overrides that `args` make to a pipeline file (`--set`, `--listen`, `--no-listen`).
pub fn overrides(args: &PipelineArgs) -> Vec<Override> {
    let mut ov = args.set.clone();
    let list =
        |v: &[String]| toml::Value::Array(v.iter().cloned().map(toml::Value::String).collect());
    if args.no_listen {
        ov.push(Override {
            target: Some("bus".into()),
            key: "listen".into(),
            value: list(&[]),
        });
    } else if !args.listen.is_empty() {
        ov.push(Override {
            target: Some("bus".into()),
            key: "listen".into(),
            value: list(&args.listen),
        });
    }
    ov
}

/// Loads a pipeline file with `args` applied. `--connect` endpoints are added to the file's
/// (or a `--set bus.connect`'s) before the file is checked, so a client-mode bus given its
/// router on the command line checks as it will run.
pub fn load(path: &Path, args: &PipelineArgs) -> Result<Pipeline> {
    let mut ov = overrides(args);
    if !args.connect.is_empty() {
        let set = ov
            .iter()
            .rev()
            .find(|o| o.target.as_deref() == Some("bus") && o.key == "connect")
            .and_then(|o| o.value.as_array().cloned());
        // A file that does not read is reported by Pipeline::load below.
        let from_file = || {
            let text = std::fs::read_to_string(path).ok()?;
            let t: toml::Table = toml::from_str(&text).ok()?;
            t.get("bus")?.get("connect")?.as_array().cloned()
        };
        let mut all = set.or_else(from_file).unwrap_or_default();
        all.extend(args.connect.iter().cloned().map(toml::Value::String));
        ov.push(Override {
            target: Some("bus".into()),
            key: "connect".into(),
            value: toml::Value::Array(all),
        });
    }
    Ok(Pipeline::load(path, &ov)?)
}

/// `touchdown fit spread`.
#[derive(Debug, clap::Args)]
pub struct SpreadArgs {
    /// The GAN model directory; spread.json is written into it.
    #[arg(long)]
    pub gan_model: PathBuf,
    /// Windows the gains are fitted on: window files (with --index) or raw flight logs
    /// (resampled at the model's dt). Repeatable.
    #[arg(long = "data", required = true)]
    pub data: Vec<PathBuf>,
    /// Of those, only these flights (comma-separated; all if none): flights the model was not
    /// fitted on, such as its own held-out flights.
    #[arg(long, value_delimiter = ',')]
    pub fit_flights: Vec<String>,
    /// Windows coverage is checked on, never fitted on. Repeatable.
    #[arg(long = "val-data", required = true)]
    pub val_data: Vec<PathBuf>,
    #[arg(long, value_delimiter = ',')]
    pub val_flights: Vec<String>,
    /// For window files: windows_index.csv, to label windows by their raw flight.
    #[arg(long)]
    pub index: Option<PathBuf>,
    #[command(flatten)]
    pub resample: ResampleArgs,
    /// Keep every N-th window of a flight.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Samples per window the gains are fitted with: the gan stage's 20, so the region an
    /// application draws from one prediction's samples is the calibrated one.
    #[arg(long, default_value_t = 20)]
    pub fit_samples: usize,
    /// Sample counts coverage is reported at, before and after.
    #[arg(long, value_delimiter = ',', default_value = "20,500")]
    pub check_samples: Vec<usize>,
    /// The coverage each step's gain aims at.
    #[arg(long, default_value_t = 0.9)]
    pub target: f64,
    #[command(flatten)]
    pub noise: NoiseArgs,
    /// Print the tables without writing spread.json.
    #[arg(long)]
    pub dry_run: bool,
}

/// `touchdown fit surprise`.
#[derive(Debug, clap::Args)]
pub struct SurpriseArgs {
    /// The GAN model directory (its generator, discriminator and spread.json); surprise.json is
    /// written into it.
    #[arg(long)]
    pub gan_model: PathBuf,
    /// Raw flight logs of normal flights the GAN was not fitted on. Repeatable.
    #[arg(long = "data", required = true)]
    pub data: Vec<PathBuf>,
    /// Of those, only these flights (comma-separated; all if none).
    #[arg(long, value_delimiter = ',')]
    pub flights: Vec<String>,
    #[command(flatten)]
    pub resample: ResampleArgs,
    /// Samples per window, as the gan stage draws them.
    #[arg(long, default_value_t = 20)]
    pub samples: usize,
    #[command(flatten)]
    pub noise: NoiseArgs,
    /// The score stage `surprise` alerts on unless its pipeline says otherwise.
    #[arg(long, value_enum, default_value = "energy")]
    pub default_score: touchdown::predict::surprise_table::ScoreKind,
}

/// `touchdown alerts`.
#[derive(Debug, clap::Args)]
pub struct AlertsArgs {
    /// The GAN model directory, with its surprise.json.
    #[arg(long)]
    pub gan_model: PathBuf,
    /// Raw flight logs of held-out normal flights. Repeatable.
    #[arg(long = "data", required = true)]
    pub data: Vec<PathBuf>,
    /// Of those, only these flights (comma-separated; all if none).
    #[arg(long, value_delimiter = ',')]
    pub flights: Vec<String>,
    /// Perturbations to measure (`none` at the same instants: alerts by chance).
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "none,gust,abort,stuck,jump"
    )]
    pub kinds: Vec<touchdown::analysis::perturb::Kind>,
    /// Perturbations per flight and kind, at seeded times.
    #[arg(long, default_value_t = 20)]
    pub per_flight: usize,
    /// Alert when p < alpha.
    #[arg(long, default_value_t = 0.01)]
    pub alpha: f64,
    #[command(flatten)]
    pub resample: ResampleArgs,
    #[command(flatten)]
    pub noise: NoiseArgs,
    #[arg(long, value_enum, default_value = "markdown")]
    pub format: Format,
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_consistent() {
        Cli::command().debug_assert();
    }
}
