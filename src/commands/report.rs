//! `mlrl report DIR [--out OUT] [--paper FILE] [--strict]`: the paper's
//! Tables 2 and 3 and Figure 2 from a sweep's (or any folder's) runs.
//!
//! Reads DIR as `report::gather` says (a sweep with `manifest.json`, one run
//! with `config.toml`, or a folder searched for runs), builds the tables
//! beside the paper's numbers (the bundled `configs/paper/results.csv`, or
//! `--paper`), and writes into OUT (default `DIR/report/`):
//!
//! ```text
//! report.md                       everything, with links to the figures
//! table2.csv table3.csv           full precision
//! table2.tex table3.tex           booktabs tables
//! tables.tex                      both, and the cells short of seeds
//! floor_ceiling.csv               every rating cell's floor, ceiling and ratings
//! paired.csv                      RbRL-KL against RbRL paired by seed
//! missing.csv                     the runs not counted, with why
//! missing_cells.csv               the cells short of seeds
//! curves/<task>_n<k>.svg, .png    Figure 2, one per task × n with a finished run
//! curves/<task>_n<k>_<p>.svg      the same for rater protocol p (calibrated,
//!                                 external) beside the paper's
//! curves/<task>.svg, .png         a task with baselines only
//! curves/overview.svg, .png       all of them in a grid (when more than one)
//! videos/<cell>.mp4               with --videos: the best run of each cell
//! ```
//!
//! `--videos` renders, for every cell but the random policy's, one
//! deterministic episode of its best run (the highest final evaluation) with
//! that run's best policy (`policy_best.json`), by `mlrl rollout --policy RUN
//! --video FILE` in a process of its own (rendering stays out of any
//! process that loads libtorch); report.md lists them under "Videos".
//!
//! `curves/` is rewritten each time. PNGs are rendered in process by resvg
//! at twice the SVG's size, with the system's fonts (the figures ask for
//! DejaVu Sans: Debian's fonts-dejavu-core, which scripts/setup.sh
//! installs), or only those in the folder `MLRL_FONT_DIR` names where it is
//! set; with no font at all the SVGs are written, a warning on stderr says
//! why the PNGs were skipped (text would be missing from them), and the
//! report still succeeds. A run whose
//! files do not parse is listed as broken with the error and warned about
//! on stderr; `--strict` makes it an input error (exit 2) instead. Prints a
//! short summary on stdout.

use crate::report::document::{self, Document, Figure};
use crate::report::gather::{self, CellKey, Outcome};
use crate::report::paper::{self, PaperTable};
use crate::report::plot::{self, Line, Panel};
use crate::report::tables::{build, Cell, Grid};
use crate::report::{curves, render, Protocol, BASELINES, PAPER_ALGORITHMS};
use anyhow::Context;
use mlrl_shared::input_error;
use mlrl_shared::policy_file::{BEST_POLICY_FILE, POLICY_FILE};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    /// A sweep directory (with manifest.json), a run directory (with
    /// config.toml) or any folder of run directories.
    dir: PathBuf,
    /// Where to write the report [default: DIR/report].
    #[arg(long)]
    out: Option<PathBuf>,
    /// The paper's numbers, in the format of configs/paper/results.csv
    /// [default: the copy built in].
    #[arg(long)]
    paper: Option<PathBuf>,
    /// Fail (exit 2) on a run whose files do not parse, instead of listing it
    /// as broken among the missing runs.
    #[arg(long)]
    strict: bool,
    /// Also render a video of each cell's best run (OUT/videos/<cell>.mp4).
    #[arg(long)]
    videos: bool,
    /// With --videos: end each video after this many steps [default: the
    /// task's time limit].
    #[arg(long, value_name = "N", requires = "videos")]
    video_steps: Option<usize>,
}

/// A folder of fonts to render the PNGs' text with, instead of the system's.
pub const FONT_DIR_VAR: &str = "MLRL_FONT_DIR";

pub fn run(args: Args) -> anyhow::Result<()> {
    let out = args.out.clone().unwrap_or_else(|| args.dir.join("report"));
    let (paper, paper_source) = match &args.paper {
        Some(p) => (PaperTable::load(p)?, p.display().to_string()),
        None => (
            PaperTable::bundled(),
            format!("{} (built in)", paper::SOURCE),
        ),
    };
    let gathered = gather::gather(&args.dir, &out)?;
    for run in &gathered.runs {
        if let Outcome::Broken { error } = &run.outcome {
            if args.strict {
                return Err(input_error!("{error}").into());
            }
            tracing::warn!("mlrl report: listing run {} as broken: {error}", run.dir);
        }
    }
    let cells = gathered.cells();
    let tables = build(&cells, &Grid::of(&cells), &paper, gathered.expected_seeds())?;

    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let write = |name: &str, text: &str| -> anyhow::Result<()> {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    };
    write("table2.csv", &render::table2_csv(&tables))?;
    write("table3.csv", &render::table3_csv(&tables))?;
    write("table2.tex", &render::latex_table2(&tables))?;
    write("table3.tex", &render::latex_table3(&tables))?;
    write("tables.tex", &render::latex(&tables))?;
    write("floor_ceiling.csv", &render::floor_ceiling_csv(&tables))?;
    write("paired.csv", &render::paired_csv(&tables))?;
    write("missing_cells.csv", &render::missing_csv(&tables))?;
    write(
        "missing.csv",
        &document::missing_runs_csv(&gathered.missing()),
    )?;

    let figures = write_figures(&out, &Grid::of(&cells), &cells, &gathered)?;
    let doc = Document {
        dir: &args.dir.display().to_string(),
        gathered: &gathered,
        tables: &tables,
        paper: &paper,
        paper_source: &paper_source,
        figures: &figures.single,
        overview: figures.overview.as_ref(),
        png_skipped: figures.png_skipped.as_deref(),
    };
    let mut markdown = document::markdown(&doc);
    if args.videos {
        let videos = write_videos(&args.dir, &out, &gathered, args.video_steps)?;
        markdown += &videos_section(&videos);
        println!("videos: {} in {}", videos.len(), out.join(VIDEOS).display());
    }
    write("report.md", &markdown)?;

    let missing = gathered.missing();
    let mut by_state: BTreeMap<&str, usize> = BTreeMap::new();
    for run in &missing {
        *by_state.entry(run.outcome.state()).or_default() += 1;
    }
    let states: Vec<String> = by_state
        .iter()
        .map(|(s, k)| format!("{k} {}", s.replace('_', " ")))
        .collect();
    let pngs = if figures.png_skipped.is_some() {
        "SVG only"
    } else {
        "SVG and PNG"
    };
    println!("report: {}", out.join("report.md").display());
    let protocols = document::protocols_line(&gathered);
    println!(
        "{}",
        protocols
            .trim_end_matches('.')
            .replacen("Rater protocols", "rater protocols", 1)
    );
    println!(
        "runs: {} counted of {}, {} missing{}",
        gathered.finished(),
        gathered.runs.len(),
        missing.len(),
        if states.is_empty() {
            String::new()
        } else {
            format!(" ({})", states.join(", "))
        }
    );
    println!(
        "figures: {} in {} ({pngs})",
        figures.single.len() + usize::from(figures.overview.is_some()),
        out.join("curves").display()
    );
    Ok(())
}

/// The folder of the report's videos, in OUT.
const VIDEOS: &str = "videos";

/// One cell's video: its best run and that run's final return.
struct Video {
    cell: String,
    run: String,
    final_return: f64,
    file: String,
}

/// The file name of a cell: `<task>_n<k>_<algorithm>` (`<task>_<algorithm>`
/// for a baseline), `_<protocol>` after it for other than the paper's.
fn cell_name(key: &CellKey) -> String {
    let mut name = key.task.clone();
    if let Some(n) = key.n {
        name += &format!("_n{n}");
    }
    name += &format!("_{}", key.algorithm);
    if let Some(p) = key.protocol.filter(|&p| p != Protocol::Paper) {
        name += &format!("_{}", p.name());
    }
    name
}

/// Renders the best finished run of every cell (but the random policy's)
/// into `out/videos/` with `mlrl rollout`; fails naming the run whose
/// rollout failed.
fn write_videos(
    dir: &Path,
    out: &Path,
    gathered: &gather::Gathered,
    steps: Option<usize>,
) -> anyhow::Result<Vec<Video>> {
    let mut best: BTreeMap<CellKey, (&gather::Run, f64)> = BTreeMap::new();
    for run in &gathered.runs {
        let (Some(key), Some(ret)) = (&run.key, run.final_return()) else {
            continue;
        };
        if key.algorithm == mlrl_shared::config::Algorithm::Random {
            continue;
        }
        let slot = best.entry(key.cell()).or_insert((run, ret));
        if ret > slot.1 {
            *slot = (run, ret);
        }
    }
    let folder = out.join(VIDEOS);
    if folder.exists() {
        std::fs::remove_dir_all(&folder)
            .with_context(|| format!("cannot clear {}", folder.display()))?;
    }
    std::fs::create_dir_all(&folder)
        .with_context(|| format!("cannot create {}", folder.display()))?;
    let exe = std::env::current_exe().context("cannot find the mlrl executable")?;
    let mut videos = Vec::new();
    for (key, (run, final_return)) in best {
        let cell = cell_name(&key);
        let file = format!("{cell}.mp4");
        let run_dir = dir.join(&run.dir);
        // The best policy; a run of an mlrl before policy_best.json, its last.
        let best_policy = run_dir.join(BEST_POLICY_FILE);
        let policy = match best_policy.exists() {
            true => best_policy,
            false => run_dir.join(POLICY_FILE),
        };
        let mut cmd = Command::new(&exe);
        cmd.arg("rollout")
            .arg("--policy")
            .arg(&policy)
            .arg("--video")
            .arg(folder.join(&file));
        if let Some(n) = steps {
            cmd.arg("--max-steps").arg(n.to_string());
        }
        let result = cmd
            .output()
            .with_context(|| format!("cannot start {}", exe.display()))?;
        anyhow::ensure!(
            result.status.success(),
            "the video of {cell} ({}): mlrl rollout failed: {}",
            run_dir.display(),
            String::from_utf8_lossy(&result.stderr).trim()
        );
        tracing::info!("mlrl report: {cell}: {} ({final_return:.1})", run.dir);
        videos.push(Video {
            cell,
            run: run.dir.clone(),
            final_return,
            file: format!("{VIDEOS}/{file}"),
        });
    }
    Ok(videos)
}

/// report.md's "Videos" section.
fn videos_section(videos: &[Video]) -> String {
    let mut out = String::from(
        "\n## Videos\n\nThe best run of each cell (its final evaluation), one \
         deterministic episode with its best policy (`policy_best.json`, or \
         `policy.json` where a run has none):\n\n\
         | cell | run | final return | video |\n|---|---|---:|---|\n",
    );
    for v in videos {
        out += &format!(
            "| {} | {} | {:.1} | [{}]({}) |\n",
            v.cell, v.run, v.final_return, v.file, v.file
        );
    }
    out
}

/// What [`write_figures`] wrote.
struct Figures {
    single: Vec<Figure>,
    overview: Option<Figure>,
    png_skipped: Option<String>,
}

/// The panels: per task, one per n and rater protocol (other than the
/// floor) at which it has RbRL or RbRL-KL runs (planned or finished), with
/// those curves, the floors of the same n and the task's baselines'; floors
/// without a cell of another protocol at their n go into the grid's first
/// protocol's panel; a task with baselines only gets one panel. Laid out as
/// the overview's rows, with a column per n × protocol of the grid (`None`:
/// no runs there). Panels of the paper's protocol are named `<task>_n<k>`,
/// others `<task>_n<k>_<protocol>`.
fn panels(
    grid: &Grid,
    cells: &[Cell],
    gathered: &gather::Gathered,
) -> Vec<Vec<Option<(String, Panel)>>> {
    let seeds = gathered.curves();
    let line = |task: &str, algorithm, n, protocol: Option<Protocol>| {
        let key = CellKey {
            task: task.to_string(),
            algorithm,
            n,
            protocol,
        };
        seeds.get(&key).map(|runs| Line {
            algorithm,
            floor: protocol == Some(Protocol::Floor),
            seeds: runs.len(),
            points: curves::mean_curve(runs),
        })
    };
    let columns: Vec<(u32, Protocol)> = grid
        .ns
        .iter()
        .flat_map(|&n| grid.protocols.iter().map(move |&p| (n, p)))
        .collect();
    let mut rows = Vec::new();
    for task in &grid.tasks {
        let baselines: Vec<Line> = BASELINES
            .iter()
            .filter_map(|&b| line(task, b, None, None))
            .collect();
        let has = |n: u32, p: Protocol| {
            cells
                .iter()
                .any(|c| &c.task == task && c.n == Some(n) && c.protocol == Some(p))
        };
        let shown = |n: u32, p: Protocol| {
            has(n, p)
                || (Some(&p) == grid.protocols.first()
                    && has(n, Protocol::Floor)
                    && !grid.protocols.iter().any(|&q| has(n, q)))
        };
        if !columns.iter().any(|&(n, p)| shown(n, p)) {
            let panel = Panel {
                title: task.clone(),
                lines: baselines,
            };
            rows.push(vec![Some((task.clone(), panel))]);
            continue;
        }
        let row = columns
            .iter()
            .map(|&(n, p)| {
                shown(n, p).then(|| {
                    let mut lines: Vec<Line> = PAPER_ALGORITHMS
                        .iter()
                        .filter_map(|&a| line(task, a, Some(n), Some(p)))
                        .collect();
                    lines.extend(
                        PAPER_ALGORITHMS
                            .iter()
                            .filter_map(|&a| line(task, a, Some(n), Some(Protocol::Floor))),
                    );
                    lines.extend(baselines.iter().cloned());
                    let (title, name) = if p == Protocol::Paper {
                        (format!("{task}, n = {n}"), format!("{task}_n{n}"))
                    } else {
                        (
                            format!("{task}, n = {n}, {p} rater"),
                            format!("{task}_n{n}_{p}"),
                        )
                    };
                    (name, Panel { title, lines })
                })
            })
            .collect();
        rows.push(row);
    }
    rows
}

/// Writes `curves/`: a figure for each panel with a curve, and the overview
/// of all panels if there is more than one.
fn write_figures(
    out: &Path,
    grid: &Grid,
    cells: &[Cell],
    gathered: &gather::Gathered,
) -> anyhow::Result<Figures> {
    let dir = out.join("curves");
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let rows = panels(grid, cells, gathered);
    let mut png = Png::default();
    let mut single = Vec::new();
    for (name, panel) in rows.iter().flatten().flatten() {
        if !panel.lines.is_empty() {
            single.push(png.write(&dir, name, &panel.title, &plot::figure(panel))?);
        }
    }
    let count = rows.iter().flatten().flatten().count();
    let overview = if count > 1 && !single.is_empty() {
        let width = rows.iter().map(Vec::len).max().unwrap_or(1);
        let grid_rows: Vec<Vec<Option<Panel>>> = rows
            .iter()
            .map(|r| {
                let mut ps: Vec<Option<Panel>> = r
                    .iter()
                    .map(|p| p.as_ref().map(|(_, p)| p.clone()))
                    .collect();
                ps.resize(width, None);
                ps
            })
            .collect();
        let title = "Learning curves: mean evaluation return ± 1 SE over seeds";
        let svg = plot::overview(title, &grid_rows);
        Some(png.write(&dir, "overview", "all tasks and n", &svg)?)
    } else {
        None
    };
    Ok(Figures {
        single,
        overview,
        png_skipped: png.skipped,
    })
}

/// Writes SVGs and renders them to PNG, with the fonts loaded once.
#[derive(Default)]
struct Png {
    /// The renderer's options with its font database; `None` until the
    /// first figure, and after it when there is no font.
    options: Option<resvg::usvg::Options<'static>>,
    /// Why PNGs are not being made; set when no font is found.
    skipped: Option<String>,
}

impl Png {
    /// Writes `curves/<name>.svg` and, if it can, `curves/<name>.png`.
    fn write(
        &mut self,
        dir: &Path,
        name: &str,
        title: &str,
        svg: &plot::Svg,
    ) -> anyhow::Result<Figure> {
        let svg_path = dir.join(format!("{name}.svg"));
        std::fs::write(&svg_path, &svg.text)
            .with_context(|| format!("cannot write {}", svg_path.display()))?;
        let mut figure = Figure {
            title: title.to_string(),
            svg: format!("curves/{name}.svg"),
            png: None,
        };
        if self.options.is_none() && self.skipped.is_none() {
            match fonts() {
                Ok(options) => self.options = Some(options),
                Err(why) => {
                    tracing::warn!("mlrl report: PNGs skipped, SVGs written: {why}");
                    self.skipped = Some(why);
                }
            }
        }
        let Some(options) = &self.options else {
            return Ok(figure);
        };
        let png_path = dir.join(format!("{name}.png"));
        match render_png(&svg.text, options, 2.0) {
            Ok(bytes) => {
                std::fs::write(&png_path, bytes)
                    .with_context(|| format!("cannot write {}", png_path.display()))?;
                figure.png = Some(format!("curves/{name}.png"));
            }
            Err(e) => tracing::warn!(
                "mlrl report: {} not rendered ({e:#}); the SVG is written",
                png_path.display()
            ),
        }
        Ok(figure)
    }
}

/// The renderer's options with the fonts of `MLRL_FONT_DIR` where it is
/// set, else the system's; an error that says so where there are none.
fn fonts() -> Result<resvg::usvg::Options<'static>, String> {
    let mut options = resvg::usvg::Options::default();
    let db = Arc::make_mut(&mut options.fontdb);
    let from = match std::env::var_os(FONT_DIR_VAR) {
        Some(dir) => {
            db.load_fonts_dir(&dir);
            format!("{FONT_DIR_VAR}={}", Path::new(&dir).display())
        }
        None => {
            db.load_system_fonts();
            "the system's font folders".to_string()
        }
    };
    if db.is_empty() {
        return Err(format!(
            "no font found in {from} for the figures' text (DejaVu Sans is in Debian's \
             fonts-dejavu-core, which scripts/setup.sh installs)"
        ));
    }
    Ok(options)
}

/// PNG bytes of SVG text rendered at `zoom` times its size.
fn render_png(svg: &str, options: &resvg::usvg::Options, zoom: f32) -> anyhow::Result<Vec<u8>> {
    let tree = resvg::usvg::Tree::from_str(svg, options).context("parsing the SVG")?;
    let size = tree.size();
    let (width, height) = (
        (size.width() * zoom).ceil() as u32,
        (size.height() * zoom).ceil() as u32,
    );
    let mut pixmap = resvg::tiny_skia::Pixmap::new(width, height)
        .with_context(|| format!("a {width}×{height} image"))?;
    resvg::render(
        &tree,
        resvg::tiny_skia::Transform::from_scale(zoom, zoom),
        &mut pixmap.as_mut(),
    );
    pixmap.encode_png().context("encoding the PNG")
}
