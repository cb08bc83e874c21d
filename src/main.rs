//! The `glint` command line: a thin edge over the library.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use clap::{Parser, Subcommand, ValueEnum};
use indicatif::HumanBytes;

use glint::build::{self, BuildOptions, BuildSummary};
use glint::engine::remote::RemoteConfig;
use glint::engine::{Event, Sink};
use glint::project;

/// glint compiles a reflectance design (a TOML project) into a surface you can mill:
/// G-code, a glTF preview and a report that predicts what the surface will reflect.
///
/// Exit codes: 0 success, 1 build failure, 2 bad project file or command line.
#[derive(Parser)]
#[command(name = "glint", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum MessageFormat {
    Human,
    Json,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum SchemaKind {
    /// The project file (`schemas/project.schema.json`).
    Project,
    /// A tile's report.json (`schemas/report.schema.json`).
    Report,
}

#[derive(clap::Args, Clone)]
struct BuildArgs {
    /// The project file.
    project: PathBuf,
    /// Output folder (default: out/<project-name>/ at the repository root).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Cache folder (default: cache/ at the repository root).
    #[arg(long)]
    cache: Option<PathBuf>,
    /// `human` (progress bars, one line per tile) or `json` (one JSON object per line).
    #[arg(long, value_enum, default_value_t = MessageFormat::Human)]
    message_format: MessageFormat,
    /// Say for every rebuilt stage why it reran (which key changed, old → new).
    #[arg(long)]
    explain: bool,
    /// Build only this tile (repeatable).
    #[arg(long = "tile")]
    tiles: Vec<String>,
    /// Share built stages through an HTTP cache server (Bazel's protocol: /ac/, /cas/);
    /// also GLINT_REMOTE_CACHE. An extra request header (e.g. authentication) comes from
    /// GLINT_REMOTE_CACHE_HEADER="Name: value". Never taken from the project file.
    #[arg(long, value_name = "URL")]
    remote_cache: Option<String>,
    /// Download from the remote cache but never upload to it.
    #[arg(long)]
    remote_cache_read_only: bool,
    /// Bound on one request to the remote cache, in seconds (connecting: at most 5 s).
    #[arg(long, value_name = "SECS", default_value_t = 60.0)]
    remote_cache_timeout: f64,
}

#[derive(Subcommand)]
enum Command {
    /// Build every tile: G-code, glTF preview, report.
    Build(BuildArgs),
    /// Rebuild on every save of the project file or a file it references.
    Watch {
        #[command(flatten)]
        args: BuildArgs,
        /// Serve the output folder with a page that follows the builds, on ADDR
        /// (default 127.0.0.1:7878). Loopback only, unless 0.0.0.0:PORT is given explicitly.
        #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = glint::serve::DEFAULT_ADDR)]
        serve: Option<String>,
        /// With --serve: open the page in the browser.
        #[arg(long, requires = "serve")]
        open: bool,
    },
    /// Parse and validate the project file only.
    Check { project: PathBuf },
    /// Print the stage graph as Graphviz DOT, marking stages fresh or stale.
    Graph {
        project: PathBuf,
        #[arg(long)]
        cache: Option<PathBuf>,
    },
    /// Print a JSON Schema: of the project file (default) or of report.json.
    Schema {
        #[arg(value_enum, default_value_t = SchemaKind::Project)]
        of: SchemaKind,
    },
    /// Remove a project's output folder.
    Clean {
        project: PathBuf,
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Inspect or trim the cache.
    Cache {
        #[command(subcommand)]
        action: CacheAction,
        /// Cache folder (default: cache/ at the repository root of the current folder, the
        /// same rule `build` uses).
        #[arg(long, global = true)]
        cache: Option<PathBuf>,
    },
    /// Write a new project file NAME.toml from a template.
    Init {
        name: String,
        /// Folder to create it in.
        #[arg(long, default_value = ".")]
        dir: PathBuf,
    },
    /// Write what an outside renderer needs to cross-check the simulations: per tile the
    /// designed facets, the as-milled raster and glint's exit distributions (builds what
    /// the cache lacks). Used by CI's Mitsuba 3 check.
    ExportSim {
        project: PathBuf,
        /// Folder to write `<tile>/{designed.json, milled.json, milled.f32, glint.json}` in.
        #[arg(long)]
        out: PathBuf,
        /// Cache folder (default: cache/ at the repository root).
        #[arg(long)]
        cache: Option<PathBuf>,
        /// Trace this many rays instead of `[design.simulation] rays` (a sharper check;
        /// the simulate stages rerun with it, the project's own results stay cached).
        #[arg(long)]
        rays: Option<u64>,
    },
    /// Measure glint's speed: cold/warm builds, annealing, drop-cutter, ray tracing.
    Bench {
        /// Fewer repetitions (for CI).
        #[arg(long)]
        quick: bool,
        /// Only the named benchmarks (warm, anneal, sampling, dropcutter, raytrace, watch;
        /// `scale`, the 300×300 spiral against the 30×30 one, `panel`, the 16-tile panel
        /// against one 20×20 tile (wall-time ratio, goal ≤ 9×, and the panel's CPU/wall,
        /// goal ≥ 1.7 on 2 cores), and `peers`, glint against OpenCAMLib, Mitsuba 3 and
        /// NumPy, run only when named).
        only: Vec<String>,
    },
}

#[derive(Subcommand)]
enum CacheAction {
    /// Sizes and counts.
    Stats,
    /// Re-hash every object and check every action entry; exit 1 if anything is damaged.
    Verify,
    /// Delete least-recently-used objects until the cache is at most SIZE (e.g. 500M, 2G).
    Gc {
        #[arg(long)]
        max_size: String,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode, Box<dyn std::error::Error>> {
    match cli.command {
        Command::Build(args) => Ok(cmd_build(&args)),
        Command::Watch { args, serve, open } => {
            let serve = match serve.as_deref().map(glint::serve::parse_addr) {
                None => None,
                Some(Ok(addr)) => Some(glint::watch::ServeOptions { addr, open }),
                Some(Err(e)) => {
                    eprintln!("error: --serve: {e}");
                    return Ok(ExitCode::from(2));
                }
            };
            let opts = match build_options(&args) {
                Ok(opts) => opts,
                Err(e) => {
                    eprintln!("error: {e}");
                    return Ok(ExitCode::from(2));
                }
            };
            Ok(glint::watch::watch(
                &args.project,
                &opts,
                args.message_format == MessageFormat::Json,
                args.explain,
                serve,
            ))
        }
        Command::Check { project } => match project::load(&project) {
            Ok(p) => {
                println!(
                    "{}: ok ({} tile{})",
                    project.display(),
                    p.tiles.len(),
                    if p.tiles.len() == 1 { "" } else { "s" }
                );
                Ok(ExitCode::SUCCESS)
            }
            Err(e) => {
                eprint!("{e}");
                Ok(ExitCode::from(2))
            }
        },
        Command::Graph { project, cache } => {
            let p = match project::load(&project) {
                Ok(p) => p,
                Err(e) => {
                    eprint!("{e}");
                    return Ok(ExitCode::from(2));
                }
            };
            let cache = cache.unwrap_or_else(|| build::default_dirs(&p).1);
            print!("{}", glint::pipeline::graph_dot(&p, &cache)?);
            Ok(ExitCode::SUCCESS)
        }
        Command::ExportSim {
            project,
            out,
            cache,
            rays,
        } => {
            let p = match project::load(&project) {
                Ok(p) => p,
                Err(e) => {
                    eprint!("{e}");
                    return Ok(ExitCode::from(2));
                }
            };
            let cache = cache.unwrap_or_else(|| build::default_dirs(&p).1);
            for (tile, files) in glint::pipeline::export_sim(&p, rays, &cache)? {
                let dir = out.join(&tile);
                std::fs::create_dir_all(&dir)?;
                for (name, bytes) in files {
                    // Temp file + rename: a reader never sees half a file.
                    let mut tmp = tempfile::NamedTempFile::new_in(&dir)?;
                    tmp.write_all(&bytes)?;
                    tmp.as_file().sync_all()?;
                    tmp.persist(dir.join(&name))?;
                }
                println!("{tile}: {}", dir.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Schema { of } => {
            match of {
                SchemaKind::Project => print!("{}", project::schema::schema_text()),
                SchemaKind::Report => print!("{}", glint::report::model::schema_text()),
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Clean { project, out } => {
            let p = match project::load(&project) {
                Ok(p) => p,
                Err(e) => {
                    eprint!("{e}");
                    return Ok(ExitCode::from(2));
                }
            };
            let out = out.unwrap_or_else(|| build::default_dirs(&p).0);
            if let Err(e) = project::files::check_write_folder("output", &out, &p.dir) {
                eprintln!("error: {e}; not removing it");
                return Ok(ExitCode::from(2));
            }
            if out.exists() {
                std::fs::remove_dir_all(&out)?;
                println!("removed {}", out.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Cache { action, cache } => {
            let dir = cache.unwrap_or_else(|| build::default_cache(Path::new(".")));
            let (store, _lock) = glint::engine::Store::open_locked(&dir, || {
                eprintln!("glint: waiting for a build to finish")
            })?;
            match action {
                CacheAction::Verify => {
                    let r = store.verify();
                    println!("cache {}", dir.display());
                    println!(
                        "  {} objects, {} action entries checked",
                        r.objects, r.actions
                    );
                    for p in &r.corrupt_objects {
                        println!("  corrupt object: {p}");
                    }
                    for p in &r.malformed_actions {
                        println!("  malformed action entry: {p}");
                    }
                    if r.dangling_actions > 0 {
                        println!(
                            "  {} action entries name objects that gc removed (misses, not damage)",
                            r.dangling_actions
                        );
                    }
                    if !r.is_clean() {
                        println!("  damaged: the next build rebuilds what these entries held");
                        return Ok(ExitCode::from(1));
                    }
                    println!("  ok");
                }
                CacheAction::Stats => {
                    let s = store.stats();
                    println!("cache {}", dir.display());
                    println!("  objects: {} ({})", s.cas_objects, HumanBytes(s.cas_bytes));
                    println!("  actions: {} ({})", s.ac_entries, HumanBytes(s.ac_bytes));
                }
                CacheAction::Gc { max_size } => {
                    let Some(max) = glint::engine::store::parse_size(&max_size) else {
                        eprintln!(
                            "error: --max-size `{max_size}`: expected a size like 500M or 2G"
                        );
                        return Ok(ExitCode::from(2));
                    };
                    let r = store.gc(max)?;
                    println!(
                        "removed {} objects ({}); {} remain",
                        r.removed_objects,
                        HumanBytes(r.removed_bytes),
                        HumanBytes(r.remaining_bytes)
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Init { name, dir } => {
            if !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
                || name.is_empty()
            {
                eprintln!("error: project name `{name}`: use letters, digits, `-` and `_`");
                return Ok(ExitCode::from(2));
            }
            let path = dir.join(format!("{name}.toml"));
            if path.exists() {
                eprintln!("error: {} exists; not overwriting it", path.display());
                return Ok(ExitCode::from(2));
            }
            std::fs::create_dir_all(&dir)?;
            glint::engine::store::write_atomic(&path, glint::template::project(&name).as_bytes())?;
            println!(
                "created {} — build it with `glint build {}`",
                path.display(),
                path.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { quick, only } => {
            glint::bench::run(quick, &only)?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// The build options of `build` and `watch`; an unusable remote-cache setting is an error
/// of the command line.
fn build_options(args: &BuildArgs) -> Result<BuildOptions, String> {
    Ok(BuildOptions {
        out: args.out.clone(),
        cache: args.cache.clone(),
        tiles: args.tiles.clone(),
        remote: remote_config(args)?,
    })
}

/// `--remote-cache` or GLINT_REMOTE_CACHE, with GLINT_REMOTE_CACHE_HEADER.
fn remote_config(args: &BuildArgs) -> Result<Option<RemoteConfig>, String> {
    let from_env = std::env::var("GLINT_REMOTE_CACHE")
        .ok()
        .filter(|u| !u.trim().is_empty());
    let Some(url) = args.remote_cache.clone().or(from_env) else {
        return Ok(None);
    };
    let t = args.remote_cache_timeout;
    if !(t.is_finite() && t > 0.0 && t <= 86_400.0) {
        return Err(format!(
            "--remote-cache-timeout {t}: a number of seconds in (0, 86400] is allowed"
        ));
    }
    let header = std::env::var("GLINT_REMOTE_CACHE_HEADER").ok();
    RemoteConfig::new(
        &url,
        args.remote_cache_read_only,
        header.as_deref().filter(|h| !h.trim().is_empty()),
        std::time::Duration::from_secs_f64(t),
    )
    .map(Some)
    .map_err(|e| e.to_string())
}

fn cmd_build(args: &BuildArgs) -> ExitCode {
    let json = args.message_format == MessageFormat::Json;
    let project = match project::load(&args.project) {
        Ok(p) => p,
        Err(e) => {
            if json {
                for d in &e.0 {
                    println!("{}", d.to_json());
                }
                println!(
                    "{}",
                    serde_json::json!({"reason": "build-finished", "success": false})
                );
            } else {
                eprint!("{e}");
            }
            return ExitCode::from(2);
        }
    };
    for t in &args.tiles {
        if !project.tiles.iter().any(|x| &x.name == t) {
            eprintln!("error: no tile named `{t}` in {}", args.project.display());
            return ExitCode::from(2);
        }
    }
    let sink: Box<dyn Sink> = if json {
        Box::new(JsonSink::default())
    } else {
        Box::new(glint::progress::HumanSink::new(args.explain, true))
    };
    let cancel = Arc::new(AtomicBool::new(false));
    let opts = match build_options(args) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    match build::build(&project, &opts, sink.as_ref(), cancel) {
        Ok(summary) => {
            finish(&summary, json);
            // A setting the design cannot meet is the project's fault: say where (exit 2).
            let settings: Vec<_> = summary
                .tiles
                .iter()
                .filter_map(|t| t.setting_error.as_ref())
                .collect();
            for d in &settings {
                if json {
                    println!("{}", d.to_json());
                } else {
                    eprint!("{d}");
                }
            }
            if !settings.is_empty() {
                ExitCode::from(2)
            } else if summary.success {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            }
        }
        Err(e) => {
            if json {
                println!(
                    "{}",
                    serde_json::json!({"reason": "build-finished", "success": false, "error": e.to_string()})
                );
            } else {
                eprintln!("error: {e}");
            }
            // An output or cache folder that may not be written is a bad command line or
            // project, not a build failure.
            if matches!(e, build::BuildError::UnsafeFolder(_)) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

/// Print the end-of-build summary.
pub fn finish(summary: &BuildSummary, json: bool) {
    if json {
        println!("{}", summary.finished_event());
        return;
    }
    for t in &summary.tiles {
        if t.ok {
            let figs: Vec<String> = t
                .figures
                .iter()
                .map(|(k, v)| format!("{k} {}", fmt_fig(*v)))
                .collect();
            eprintln!(
                "  {:>8} {}  {}  → {}",
                "ok",
                t.tile,
                figs.join(", "),
                t.out_dir.display()
            );
            for w in &t.warnings {
                eprintln!("  {:>8} tile `{}`: {w}", "warning", t.tile);
            }
        } else {
            eprintln!(
                "  {:>8} {}: {}",
                "FAILED",
                t.tile,
                t.error.as_deref().unwrap_or("")
            );
        }
    }
    if let Some(p) = &summary.panel {
        if p.ok {
            eprintln!(
                "  {:>8} panel: {} tiles ({} distinct), {} lines, est {:.2} min  → {}",
                "ok",
                p.tiles,
                p.distinct,
                p.lines,
                p.minutes,
                p.out_dir.join("panel.gcode").display()
            );
        } else {
            eprintln!(
                "  {:>8} panel: {}",
                "FAILED",
                p.error.as_deref().unwrap_or("")
            );
        }
    }
    let remote = if summary.remote > 0 {
        format!(" ({} downloaded from the remote cache)", summary.remote)
    } else {
        String::new()
    };
    eprintln!(
        "{} in {:.2} s: {} stage{} built, {} fresh{remote}",
        if summary.success {
            "finished"
        } else {
            "failed"
        },
        summary.ms / 1000.0,
        summary.built,
        if summary.built == 1 { "" } else { "s" },
        summary.fresh
    );
}

fn fmt_fig(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e9 {
        format!("{v:.0}")
    } else {
        format!("{v:.4}")
    }
}

/// One JSON object per line on stdout (DESIGN.md §4).
#[derive(Default)]
struct JsonSink {
    out: Mutex<()>,
}

impl Sink for JsonSink {
    fn event(&self, e: &Event) {
        if matches!(e, Event::StageStarted { .. }) {
            return;
        }
        let line = serde_json::to_string(e).unwrap_or_default();
        let _g = self.out.lock();
        let mut o = std::io::stdout().lock();
        let _ = writeln!(o, "{line}");
        let _ = o.flush();
    }
}
