//! The slurm executor: one job array whose tasks are a sweep's unfinished
//! runs, and the array task itself (`mlrl sweep run-index DIR I`).
//!
//! The script, `SWEEP_DIR/sweep.sbatch`, holds the absolute paths of the mlrl
//! binary and the sweep directory, so the nodes need the same file system
//! but not mlrl on their PATH. Array task ids are manifest indices, so a
//! resubmission covers exactly the runs not done (`--array=0,3,5-9`).
//! `[slurm]` fields left out are left to the cluster (partition, memory, time
//! limit), except `--cpus-per-task`: the largest `actors.processes` of the
//! runs submitted. Each array task prints one line per event to
//! `SWEEP_DIR/slurm/<job>_<task>.log`; the run's own output goes to its
//! `log.txt`, as with the local executor.
//!
//! Not for: watching the array (`squeue`, `mlrl sweep status DIR`) or
//! cancelling it (`scancel`); a cancelled task's run stays `running` and
//! the next submission includes it.

use super::child::{self, Outcome};
use super::local::Finish;
use super::spec::SlurmSettings;
use mlrl_shared::run_dir::Manifest;
use mlrl_shared::{input_error, InputError};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The script's file name in the sweep directory.
pub const SCRIPT: &str = "sweep.sbatch";
/// The array tasks' output folder in the sweep directory.
pub const LOGS: &str = "slurm";

/// What the job array needs.
pub struct ArrayJob<'a> {
    pub settings: &'a SlurmSettings,
    pub sweep: &'a str,
    /// Absolute.
    pub sweep_dir: &'a Path,
    /// Absolute: the mlrl binary the tasks run.
    pub exe: &'a Path,
    /// Manifest indices of the runs to submit, ascending.
    pub indices: &'a [usize],
    /// `--cpus-per-task` unless the settings give it.
    pub default_cpus: u32,
}

impl ArrayJob<'_> {
    pub fn job_name(&self) -> String {
        self.settings
            .job_name
            .clone()
            .unwrap_or_else(|| format!("mlrl-{}", self.sweep))
    }

    /// The sbatch script.
    pub fn script(&self) -> String {
        let s = self.settings;
        let dir = self.sweep_dir.display();
        let mut array = array_spec(self.indices);
        if let Some(n) = s.max_parallel {
            array.push_str(&format!("%{n}"));
        }
        let mut lines = vec![
            "#!/bin/bash".to_string(),
            format!(
                "# mlrl sweep `{}`: one array task per unfinished run ({} runs); a task's id is",
                self.sweep,
                self.indices.len()
            ),
            format!("# its run's index in {dir}/manifest.json. Written by `mlrl sweep --executor slurm`."),
            format!("#SBATCH --job-name={}", self.job_name()),
            format!("#SBATCH --array={array}"),
            format!(
                "#SBATCH --cpus-per-task={}",
                s.cpus_per_task.unwrap_or(self.default_cpus)
            ),
        ];
        if let Some(mem) = &s.mem {
            lines.push(format!("#SBATCH --mem={mem}"));
        }
        if let Some(time) = &s.time {
            lines.push(format!("#SBATCH --time={time}"));
        }
        if let Some(partition) = &s.partition {
            lines.push(format!("#SBATCH --partition={partition}"));
        }
        lines.push(format!("#SBATCH --output={dir}/{LOGS}/%A_%a.log"));
        for extra in &s.extra {
            lines.push(format!("#SBATCH {extra}"));
        }
        lines.push(format!(
            "exec {} sweep run-index {} \"$SLURM_ARRAY_TASK_ID\"",
            shell_quote(&self.exe.display().to_string()),
            shell_quote(&dir.to_string())
        ));
        let mut text = lines.join("\n");
        text.push('\n');
        text
    }
}

/// Indices as sbatch's `--array` wants them: ascending, runs of consecutive
/// indices as ranges, `0,3,5-9`.
pub fn array_spec(indices: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < indices.len() {
        let start = indices[i];
        let mut end = start;
        while i + 1 < indices.len() && indices[i + 1] == end + 1 {
            end += 1;
            i += 1;
        }
        parts.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

/// `'text'` for bash, with `'` written as `'\''`.
fn shell_quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

/// The ids of jobs with this name in the queue, if `squeue` answers.
pub fn queued(job_name: &str) -> Option<Vec<String>> {
    let out = Command::new("squeue")
        .args(["--noheader", "--format=%i"])
        .arg(format!("--name={job_name}"))
        .stderr(Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    Some(text.split_whitespace().map(str::to_string).collect())
}

/// A submitted array: its id, and how sbatch ended (with `--wait`: how the
/// array did, the highest exit status of its tasks).
pub struct Submitted {
    pub job: String,
    pub status: std::process::ExitStatus,
}

impl Submitted {
    pub fn success(&self) -> bool {
        self.status.success()
    }
}

/// Submits the script with `sbatch --parsable` (and `--wait`), printing the
/// job id on stdout as soon as sbatch does. sbatch missing, or failing
/// without a job id, is an error.
pub fn submit(script: &Path, wait: bool) -> anyhow::Result<Submitted> {
    let mut cmd = Command::new("sbatch");
    cmd.arg("--parsable");
    if wait {
        cmd.arg("--wait");
    }
    let mut child = cmd
        .arg(script)
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => anyhow::anyhow!(
                "sbatch not found: the slurm executor needs SLURM's client commands on PATH \
                 (scripts/setup.sh installs slurm-wlm here); --dry-run writes the script without it"
            ),
            _ => anyhow::anyhow!("starting sbatch: {e}"),
        })?;
    let mut stdout = BufReader::new(child.stdout.take().expect("piped"));
    let mut first = String::new();
    stdout.read_line(&mut first)?;
    // --parsable prints `jobid` or `jobid;cluster`.
    let job = first.trim().split(';').next().unwrap_or("").to_string();
    if !job.is_empty() {
        println!("{job}");
        let waiting = if wait { "; waiting for it to end" } else { "" };
        tracing::info!("submitted job array {job} ({}){waiting}", script.display());
    }
    let status = child.wait()?;
    if job.is_empty() {
        anyhow::bail!("sbatch {} printed no job id ({status})", script.display());
    }
    if !wait && !status.success() {
        anyhow::bail!("sbatch {} failed ({status})", script.display());
    }
    Ok(Submitted { job, status })
}

/// `mlrl sweep run-index DIR I`: trains the manifest's run `index` as a
/// child process, unless it is done. Prints one line per event.
pub fn run_index(exe: &Path, sweep_dir: &Path, index: usize) -> anyhow::Result<Finish> {
    let manifest = Manifest::read(sweep_dir)?;
    let Some(r) = manifest.runs.iter().find(|r| r.index == index) else {
        let err: InputError = input_error!(
            "{}/manifest.json has no run with index {index} (it has 0 to {})",
            sweep_dir.display(),
            manifest.runs.len().saturating_sub(1)
        );
        return Err(err.into());
    };
    let run = r.run_dir(sweep_dir);
    if run.is_done() {
        println!("{} (run {index}): already done, skipped", r.name);
        return Ok(Finish::Done);
    }
    child::catch_stop_signals();
    let started = Instant::now();
    let mut child = child::start(exe, &run, &r.name)?;
    println!(
        "{} (run {index}): started, output in {}/log.txt",
        r.name,
        run.path.display()
    );
    let exit = loop {
        if let Some(signal) = child::stop_signal() {
            // Under Slurm's default KillWait (30 s), after which it kills
            // the step itself.
            child::stop(&mut [&mut child], Duration::from_secs(25));
            println!(
                "{} (run {index}): stopped by {}; its status stays running, so it reruns next time",
                r.name,
                child::signal_name(signal)
            );
            return Ok(Finish::Stopped(signal));
        }
        if let Some(exit) = child.try_wait()? {
            break exit;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let took = super::status::format_secs(started.elapsed().as_secs_f64());
    Ok(match child::settle(&run, exit) {
        Outcome::Done => {
            println!("{} (run {index}): done in {took}", r.name);
            Finish::Done
        }
        Outcome::Failed(why) => {
            println!("{} (run {index}): FAILED after {took}: {why}", r.name);
            Finish::Failed(vec![(r.name.clone(), why)])
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    #[test]
    fn array_specs_compress_consecutive_indices() {
        assert_eq!(array_spec(&[0, 3, 5, 6, 7, 8, 9]), "0,3,5-9");
        assert_eq!(array_spec(&[4]), "4");
        assert_eq!(array_spec(&[0, 1, 2]), "0-2");
        assert_eq!(array_spec(&[1, 2, 4, 5]), "1-2,4-5");
        assert_eq!(array_spec(&[]), "");
    }

    #[test]
    fn the_script_has_the_resources_and_the_baked_paths() {
        let settings = SlurmSettings {
            partition: Some("gpu".into()),
            mem: Some("8G".into()),
            time: Some("24:00:00".into()),
            max_parallel: Some(50),
            extra: vec!["--account=x".into()],
            ..Default::default()
        };
        let dir = PathBuf::from("/data/it's/sweep");
        let exe = PathBuf::from("/opt/mlrl/bin/mlrl");
        let job = ArrayJob {
            settings: &settings,
            sweep: "quick",
            sweep_dir: &dir,
            exe: &exe,
            indices: &[0, 1, 2, 7],
            default_cpus: 2,
        };
        let script = job.script();
        for line in [
            "#!/bin/bash\n",
            "\n#SBATCH --job-name=mlrl-quick\n",
            "\n#SBATCH --array=0-2,7%50\n",
            "\n#SBATCH --cpus-per-task=2\n",
            "\n#SBATCH --mem=8G\n",
            "\n#SBATCH --time=24:00:00\n",
            "\n#SBATCH --partition=gpu\n",
            "\n#SBATCH --output=/data/it's/sweep/slurm/%A_%a.log\n",
            "\n#SBATCH --account=x\n",
            "\nexec '/opt/mlrl/bin/mlrl' sweep run-index '/data/it'\\''s/sweep' \"$SLURM_ARRAY_TASK_ID\"\n",
        ] {
            assert!(script.contains(line), "{line:?} missing from:\n{script}");
        }
        // Every #SBATCH line comes before the first command.
        let exec_at = script.find("\nexec ").unwrap();
        assert!(script.rfind("#SBATCH").unwrap() < exec_at);

        let bare = SlurmSettings::default();
        let script = ArrayJob {
            settings: &bare,
            default_cpus: 1,
            ..job
        }
        .script();
        assert!(script.contains("--array=0-2,7\n") && script.contains("--cpus-per-task=1\n"));
        assert!(
            !script.contains("--mem")
                && !script.contains("--partition")
                && !script.contains("--time")
        );
    }
}
