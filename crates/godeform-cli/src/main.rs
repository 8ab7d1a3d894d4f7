//! The `godeform` command. Exit codes: 0 success, 1 a finished run that failed a check
//! (`eval` with pairs it could not score), 2 an error (bad input, unreadable file), with
//! the cause on stderr. A closed stdout (`godeform ... | head`) ends the run quietly
//! with 0; any other failed write to stdout (a full disk) is an error.

/// `eprintln!` for notes (what the run did, not what went wrong), silent under
/// `--quiet`.
macro_rules! note {
    ($($arg:tt)*) => {
        if !$crate::quiet() {
            eprintln!($($arg)*);
        }
    };
}

/// `println!` for results: a failed write to stdout returns an error from the enclosing
/// function instead of panicking (see [`write_stdout`]).
macro_rules! outln {
    ($($arg:tt)*) => {
        if let Err(e) = $crate::write_stdout(format_args!($($arg)*)) {
            return Err(e.into());
        }
    };
}

mod bench;
mod caption;
mod dataset;
mod deform;
mod eval;
mod eval_model;
mod fit;
mod grasp;
mod hand_grasp;
mod masks;
mod metrics;
mod outputs;
mod recording;
mod report;
mod shapes;
mod template;
mod transfer;

use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};

/// Shape recovery by template deformation, and the geometry around it.
#[derive(Parser)]
#[command(
    name = "godeform",
    version,
    about,
    after_help = "Exit status: 0 when everything asked for was done; 1 when some items could \
                  not be (eval: pairs not scored, each named on stderr, the rest scored); 2 on \
                  an error (a bad file or option, named with the problem)."
)]
struct Cli {
    /// Print no progress bars and no notes on stderr (warnings, errors and the results
    /// still print).
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

/// Set once from `--quiet` before any command runs.
static QUIET: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Whether `--quiet` was given.
pub fn quiet() -> bool {
    QUIET.load(std::sync::atomic::Ordering::Relaxed)
}

/// Opens the backend of `choice`, noting a fallback to the CPU (unless `--quiet`).
pub fn open_backend(
    choice: godeform_gpu::DeviceChoice,
) -> anyhow::Result<std::sync::Arc<dyn godeform_gpu::Backend>> {
    let (backend, fallback) = choice.open_with_fallback()?;
    if let Some(e) = fallback {
        note!("godeform: {e}; running on the CPU");
    }
    Ok(backend)
}

/// A progress bar of `len` steps drawn with `template` (indicatif's syntax) on stderr;
/// hidden under `--quiet` (and, by indicatif, when stderr is not a terminal).
pub fn progress_bar(len: u64, template: &str) -> indicatif::ProgressBar {
    if quiet() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template(template)
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

#[derive(Subcommand)]
enum Command {
    /// Chamfer distance and EMD between two point clouds or meshes (PLY, OBJ, NPY).
    #[command(
        after_help = "Examples:\n  godeform metrics deformed.ply assets/examples/mug/points.ply\n  godeform metrics a.ply b.ply --chamfer-only --format json"
    )]
    Metrics(metrics::Args),
    /// Benchmarks (`godeform bench kernels`).
    #[command(
        after_help = "Examples:\n  godeform bench kernels\n  godeform bench data\n  godeform bench salient --gpu"
    )]
    Bench(bench::Args),
    /// The procedural shape families (`godeform shapes sheet OUT.png`).
    #[command(
        after_help = "Examples:\n  godeform shapes sheet families.png\n  godeform shapes sheet meshes.png --meshes my_meshes/"
    )]
    Shapes(shapes::Args),
    /// Datasets (`godeform dataset generate OUT`).
    #[command(
        after_help = "Examples:\n  godeform dataset generate data/ --shapes-per-category 20\n  godeform dataset import my_meshes/ data/ --up z\n  godeform dataset merge data/"
    )]
    Dataset(dataset::Args),
    /// CD, EMD and S-IoU of methods over a dataset, in the paper's Table 1 layout.
    ///
    /// Exit status: 0 when every pair was scored, 1 when some could not be (each named
    /// on stderr, the rest scored), 2 on an error.
    #[command(
        after_help = "Examples:\n  godeform eval data/ --method model --selection random,retrieved\n  godeform eval data/ --method identity --method fit --report report.html\n  godeform eval data/ --method model --mask auto --limit 5"
    )]
    Eval(eval::Args),
    /// One self-contained HTML report of a dataset's evaluation results: Table 1,
    /// paired differences, per-category bars, the grid and interactive 3D views.
    #[command(
        after_help = "Examples:\n  godeform report data/\n  godeform report data/ --out report.html"
    )]
    Report(report::html::Args),
    /// The classical baseline: a template fitted to a depth map's partial cloud.
    #[command(
        after_help = "Examples:\n  godeform fit --template assets/templates/mug/mug_0000 --depth depth.png --camera camera.json --out fit.ply --render fit.png"
    )]
    Fit(fit::Args),
    /// The network's deformation of a template onto the object in each image.
    #[command(
        after_help = "Examples:\n  godeform deform --template assets/templates/mug/mug_0000 --image assets/examples/mug/rgb.png\n  godeform deform --template t.ply --image photo.jpg --mask auto --mesh-out mug.glb --render panel.png\n  godeform deform --template t.ply --mcap-in log.mcap --topic /camera/image_raw --out-mcap out.mcap"
    )]
    Deform(Box<deform::Args>),
    /// Templates for the network (`godeform template prepare t.ply`).
    #[command(after_help = "Examples:\n  godeform template prepare assets/templates/mug/mug_0000")]
    Template(template::Args),
    /// Template attributes and keypoints moved onto a deformed shape (and onto a target).
    #[command(
        after_help = "Examples:\n  godeform transfer --template assets/templates/mug/mug_0000 --deformed deformed.ply --attributes contacts.npy --out contacts.ply"
    )]
    Transfer(transfer::Args),
    /// A grasp moved onto a deformed shape, with its force closure and epsilon quality;
    /// or, with --hand, a multi-fingered hand grasp synthesised on it.
    #[command(
        after_help = "Examples:\n  godeform grasp --grasp grasp.json --template assets/templates/mug/mug_0000 --deformed deformed.ply --out moved.json --render grasp.png\n  godeform grasp --hand shadow --template assets/templates/mug/mug_0000 --image assets/examples/mug/rgb.png --contacts contact.npy --object-size 0.15 --out hand.json --hand-mesh hand.glb --render hand.png\n  godeform grasp --hand shadow --template assets/templates/mug/mug_0000 --image assets/photos/coffee.png --contact-part outside --object-size 0.14 --out hand.json"
    )]
    Grasp(grasp::Args),
    /// The shell completion script for bash, zsh, fish, elvish or powershell, on stdout
    /// (`godeform completions bash > ~/.local/share/bash-completion/completions/godeform`).
    #[command(
        after_help = "Examples:\n  godeform completions bash > ~/.local/share/bash-completion/completions/godeform\n  godeform completions zsh > ~/.zfunc/_godeform"
    )]
    Completions {
        /// The shell.
        shell: clap_complete::Shell,
    },
}

pub use report::Format;

/// `--shard I/N` (`eval`, `dataset`): the I-th (0-based) of N jobs.
fn parse_shard(s: &str) -> anyhow::Result<(usize, usize)> {
    let parsed = s.split_once('/').and_then(|(i, n)| {
        Some((
            i.trim().parse::<usize>().ok()?,
            n.trim().parse::<usize>().ok()?,
        ))
    });
    match parsed {
        Some((i, n)) if n > 0 && i < n => Ok((i, n)),
        _ => anyhow::bail!("--shard {s:?}: expected I/N with 0 <= I < N"),
    }
}

/// Writes one line to stdout. The error of a closed pipe is [`StdoutClosed`], so that
/// `main` can end quietly as Unix tools do.
fn write_stdout(line: std::fmt::Arguments<'_>) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{line}").and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Err(StdoutClosed.into()),
        Err(e) => Err(anyhow::Error::new(e).context("writing to stdout")),
    }
}

/// What a command line clap did not run ends with: its help or version on stdout (exit
/// 0, or 2 when stdout cannot take it: `godeform --help >/dev/full`; a closed pipe is
/// quiet), or the usage error on stderr (exit 2).
fn parse_failure(e: &clap::Error) -> ExitCode {
    use clap::error::ErrorKind::{DisplayHelp, DisplayVersion};
    if !matches!(e.kind(), DisplayHelp | DisplayVersion) {
        // Usage errors: clap's own message and exit code (2), to stderr.
        let _ = e.print();
        return ExitCode::from(2);
    }
    use std::io::IsTerminal;
    let styled = e.render();
    let text = if std::io::stdout().is_terminal() {
        styled.ansi().to_string()
    } else {
        styled.to_string()
    };
    match write_stdout(format_args!("{}", text.trim_end())) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) if err.is::<StdoutClosed>() => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("godeform: error: {err:#}");
            ExitCode::from(2)
        }
    }
}

/// The reader of stdout went away (a closed pipe).
#[derive(Debug)]
struct StdoutClosed;

impl std::fmt::Display for StdoutClosed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("stdout was closed")
    }
}

impl std::error::Error for StdoutClosed {}

/// Writes the completion script of `shell` to stdout (generated into memory first: the
/// generator panics on a failed write, stdout's errors are reported here instead).
fn completions(shell: clap_complete::Shell) -> anyhow::Result<()> {
    let mut script = Vec::new();
    clap_complete::generate(shell, &mut Cli::command(), "godeform", &mut script);
    let text = String::from_utf8(script)?;
    write_stdout(format_args!("{}", text.trim_end()))
}

fn main() -> ExitCode {
    // Mesa's Vulkan device-select layer looks for a display while wgpu lists adapters,
    // and on a machine without one prints "error: XDG_RUNTIME_DIR is invalid or not set
    // in the environment." twice on every run. Without a display session there is no
    // display to choose by, so the layer is left out, unless the user set it up.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none()
        && std::env::var_os("NODEVICE_SELECT").is_none()
    {
        // SAFETY: the first statement of main, before any other thread exists.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return parse_failure(&e),
    };
    QUIET.store(cli.quiet, std::sync::atomic::Ordering::Relaxed);
    let result = match cli.command {
        Command::Eval(args) => eval::run(&args),
        Command::Report(args) => report::html::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Fit(args) => fit::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Deform(args) => deform::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Template(args) => template::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Transfer(args) => transfer::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Grasp(args) => grasp::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Metrics(args) => metrics::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Bench(args) => bench::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Shapes(args) => shapes::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Dataset(args) => dataset::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Completions { shell } => completions(shell).map(|()| ExitCode::SUCCESS),
    };
    match result {
        Ok(code) => code,
        Err(err) if err.chain().any(|c| c.is::<StdoutClosed>()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("godeform: error: {err:#}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every subcommand's help has examples, and every example parses as the command line
    /// it shows (the words before a shell redirection).
    #[test]
    fn every_subcommand_has_examples_that_parse() {
        let cli = Cli::command();
        for sub in cli.get_subcommands() {
            let help = sub
                .get_after_help()
                .map(|h| h.to_string())
                .unwrap_or_default();
            let examples: Vec<&str> = help
                .strip_prefix("Examples:\n")
                .unwrap_or_else(|| panic!("{}: no Examples section", sub.get_name()))
                .lines()
                .map(str::trim)
                .collect();
            assert!(!examples.is_empty(), "{}", sub.get_name());
            for line in examples {
                let words: Vec<&str> = line.split_whitespace().take_while(|w| *w != ">").collect();
                assert_eq!(words.get(1), Some(&sub.get_name()), "{line}");
                if let Err(e) = Cli::try_parse_from(&words) {
                    panic!("`{line}` does not parse: {e}");
                }
            }
        }
    }
}
