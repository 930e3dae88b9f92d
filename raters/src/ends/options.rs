//! What a rater works on, resolved once for every rater: from an [`Input`]
//! (`--segments FILE` or `--run-dir RUN`), the [`Options`]: the segments
//! file and whether to follow it, the state directory (store, videos,
//! metrics), the [`Rating`] settings, and the run whose live training the
//! rater can attach to.

use mlrl_shared::config::{
    check_classes, check_labels, check_ratings_per_segment, default_labels, Aggregate, Config,
};
use mlrl_shared::run_dir::{CONFIG, RATINGS_DB, SEGMENTS, STATUS};
use mlrl_shared::{input_error, InputError};
use std::path::{Path, PathBuf};

/// How ratings are gathered.
#[derive(Debug, Clone, PartialEq)]
pub struct Rating {
    pub classes: u32,
    pub labels: Vec<String>,
    pub ratings_per_segment: u32,
    pub aggregate: Aggregate,
}

impl Rating {
    /// Checks the values; errors name the flag.
    pub fn new(
        classes: u32,
        labels: Option<Vec<String>>,
        ratings_per_segment: u32,
        aggregate: Aggregate,
    ) -> Result<Rating, InputError> {
        check_classes("--classes", classes)?;
        check_ratings_per_segment("--ratings-per-segment", ratings_per_segment)?;
        let labels = match labels {
            None => default_labels(classes),
            Some(l) => {
                check_labels(("--labels", &l), ("--classes", classes))?;
                l.into_iter().map(|s| s.trim().to_string()).collect()
            }
        };
        Ok(Rating {
            classes,
            labels,
            ratings_per_segment,
            aggregate,
        })
    }
}

/// Where a rater's segments come from, as given on its command line.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// `--segments FILE`: segments saved earlier, rated with `rating`; the
    /// state directory defaults to `FILE.rater/`.
    Segments {
        file: PathBuf,
        state_dir: Option<PathBuf>,
        rating: Rating,
    },
    /// `--run-dir RUN`: the rating settings of `RUN/config.toml`, the store
    /// in `RUN`, segments from `RUN/segments.jsonl` (followed; it need not
    /// exist) and from the run's live training.
    RunDir(PathBuf),
}

/// What a run directory with neither `segments.jsonl` nor a started
/// training (no `status.json`) is to a rater.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NothingYet {
    /// Nothing to rate: an input error at once (the web rater).
    Refuse,
    /// Its training will feed the rater: wait for it (the simulated rater).
    Wait,
}

/// What a rater works on.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// The segments file and whether to follow it as it grows.
    pub segments: PathBuf,
    pub follow: bool,
    /// Holds `ratings.sqlite`, `videos/`, `rater_metrics.csv`, `rater_secret`.
    pub state_dir: PathBuf,
    pub rating: Rating,
    /// The run directory the store belongs to (`--run-dir RUN`, or a state
    /// directory holding a run's `config.toml`): the web rater attaches to
    /// its live training whenever there is one; the simulated rater does
    /// with `--run-dir` only.
    pub run: Option<PathBuf>,
}

impl Options {
    /// The one way from an [`Input`] to the options: a segments file read
    /// once; a run directory's `segments.jsonl` followed, with the run's
    /// rating settings, its missing file treated as `nothing_yet` says.
    /// Errors name the flag or the file.
    pub fn resolve(input: &Input, nothing_yet: NothingYet) -> Result<Options, InputError> {
        match input {
            Input::Segments {
                file,
                state_dir,
                rating,
            } => {
                let state_dir = state_dir.clone().unwrap_or_else(|| {
                    let mut name = file.as_os_str().to_owned();
                    name.push(".rater");
                    PathBuf::from(name)
                });
                Ok(Options {
                    segments: file.clone(),
                    follow: false,
                    run: run_dir_of_store(&state_dir.join(RATINGS_DB)),
                    state_dir,
                    rating: rating.clone(),
                })
            }
            Input::RunDir(run) => {
                if !run.is_dir() {
                    return Err(input_error!(
                        "--run-dir {}: no such directory",
                        run.display()
                    ));
                }
                let config = Config::load(run.join(CONFIG), &[])?;
                let r = &config.rating;
                let rating = Rating::new(
                    r.classes,
                    Some(r.labels()),
                    r.ratings_per_segment,
                    r.aggregate,
                )?;
                let segments = run.join(SEGMENTS);
                if nothing_yet == NothingYet::Refuse
                    && !segments.is_file()
                    && !run.join(STATUS).is_file()
                {
                    return Err(input_error!(
                        "{} has no {SEGMENTS} and no training has started there: there is \
                         nothing to rate yet. Start its training (`mlrl train --run-dir {}`) \
                         and this rater attaches to it, or rate saved segments with \
                         `--segments FILE` (or put them at {})",
                        run.display(),
                        run.display(),
                        segments.display()
                    ));
                }
                Ok(Options {
                    segments,
                    follow: true,
                    state_dir: run.clone(),
                    rating,
                    run: Some(run.clone()),
                })
            }
        }
    }
}

/// The run directory a store at `store_path` belongs to, if it is one (its
/// directory holds a `config.toml`).
pub fn run_dir_of_store(store_path: &Path) -> Option<PathBuf> {
    let dir = store_path.parent()?;
    dir.join(CONFIG).is_file().then(|| dir.to_path_buf())
}
