//! `twinchange`: the command-line interface. Each subcommand lives in `src/cli/`.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "twinchange",
    version,
    about = "Geometric change detection for digital twins: DMD motion, YOLOv5 detection, PoseFromShape pose, CAD views and scene rendering"
)]
struct Cli {
    /// Worker threads (default: TWINCHANGE_THREADS, else all cores).
    #[arg(long, global = true)]
    threads: Option<usize>,
    /// Less resident memory, slower on small maps: no layer keeps Winograd-transformed
    /// weights (by default the small-map forms of ResNet's layer3/4 do; F(4,3) layers
    /// never keep them) (default: TWINCHANGE_LOW_MEMORY, else off).
    #[arg(long, global = true)]
    low_memory: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the tensors (name, dtype, shape), parameter count and metadata of a safetensors file.
    Inspect(cli::inspect::InspectArgs),
    /// Detect objects with a YOLOv5 model.
    Detect(cli::yolo::DetectArgs),
    /// Estimate an object's pose with PoseFromShape.
    Pose(cli::pose::PoseArgs),
    /// Find motion in a video stream with DMD; emit motion events.
    Motion(Box<cli::motion::MotionArgs>),
    /// Score foreground masks against CDnet 2014 ground truth.
    MotionEval(cli::motion::EvalArgs),
    /// Render the reference 216-view grid of a mesh.
    RenderViews(cli::render::ViewsArgs),
    /// Render a scene (or an animation) to images.
    RenderScene(cli::render::SceneArgs),
    /// Benchmarks (one JSON line per case with --json).
    #[command(subcommand)]
    Bench(cli::bench::BenchCommand),
}

impl Command {
    /// Whether the command holds a model's large long-lived buffers, and so wants freed large
    /// buffers returned to the OS at once (`runtime::release_freed_memory`). The motion and
    /// rendering commands make and drop the same buffers again and again and keep the C
    /// allocator's reuse instead (`motion --detect` trims after loading its detector).
    fn holds_models(&self) -> bool {
        use cli::bench::BenchCommand;
        !matches!(
            self,
            Command::Motion(_)
                | Command::MotionEval(_)
                | Command::RenderViews(_)
                | Command::RenderScene(_)
                | Command::Bench(BenchCommand::Dmd(_) | BenchCommand::Render(_))
        )
    }
}

fn main() {
    twinchange::runtime::default_sigpipe();
    let cli = Cli::parse();
    if cli.command.holds_models() {
        // Before any other thread runs (mallopt).
        twinchange::runtime::release_freed_memory();
    }
    let result = twinchange::runtime::init_memory_policy(cli.low_memory.then_some(true))
        .and_then(|_| twinchange::runtime::init_threads(cli.threads))
        .and_then(|threads| match cli.command {
            Command::Inspect(a) => cli::inspect::inspect(a),
            Command::Detect(a) => cli::yolo::detect(a),
            Command::Pose(a) => cli::pose::pose(a),
            Command::Motion(a) => cli::motion::motion(*a),
            Command::MotionEval(a) => cli::motion::eval(a),
            Command::RenderViews(a) => cli::render::views(a),
            Command::RenderScene(a) => cli::render::scene(a),
            Command::Bench(b) => cli::bench::run(b, threads),
        });
    if let Err(e) = result {
        eprintln!("error: {e}");
        let mut source = std::error::Error::source(&e);
        while let Some(s) = source {
            eprintln!("  caused by: {s}");
            source = s.source();
        }
        std::process::exit(1);
    }
}
