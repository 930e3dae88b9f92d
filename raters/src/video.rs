//! Segment videos for people to watch: each segment's physics states rendered
//! with MuJoCo's offscreen renderer (`mlrl_actors::render`, EGL, headless) and
//! encoded by `ffmpeg` as a looping-friendly WebM (VP9), once per segment.
//!
//! [`VideoCache`] owns one render thread (an EGL context belongs to the thread
//! that made it, and a renderer per task model is kept there). Segments are
//! rendered in the order they were requested; a finished video is
//! `DIR/<id>.webm`, written to a temporary name and renamed, so a file with
//! the final name is always complete — which also makes the cache survive a
//! restart of the rater process. A failure is kept in memory (and written to
//! `DIR/<id>.error`) so a broken segment is not retried forever.
//!
//! The video plays in real time: one frame per agent step at `1 / control
//! timestep` frames per second (cartpole-balance 100, walker-walk 40), so a
//! 50-step segment lasts 0.5 to 2.5 s; the page slows it down on request.
//!
//! Cost here (2-core VM, llvmpipe, 320×240): rendering 22-50 ms a frame
//! (`mlrl-bench --bin render`), encoding well under that; see the test
//! `raters/tests/video.rs` and `mlrl-bench --bin render` for measured figures.

use mlrl_actors::render::{default_camera, encode_video, Renderer, VideoFormat, HEIGHT, WIDTH};
use mlrl_actors::Env;
use mlrl_shared::segments_file::{valid_id, SegmentRecord};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Where a segment's video stands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum VideoStatus {
    /// Never requested (and not on disk).
    Missing,
    /// Waiting for or in the render thread.
    Queued,
    /// `DIR/<id>.webm` is complete.
    Ready,
    /// Rendering or encoding failed; the message says why.
    Failed(String),
}

/// Renders and encodes segment videos in a background thread; see the module docs.
pub struct VideoCache {
    dir: PathBuf,
    jobs: crossbeam_channel::Sender<(SegmentRecord, Instant)>,
    status: Arc<Mutex<HashMap<String, VideoStatus>>>,
}

impl VideoCache {
    /// A cache in `dir` (created if needed) with its render thread.
    pub fn new(dir: &Path) -> std::io::Result<VideoCache> {
        std::fs::create_dir_all(dir)?;
        let (tx, rx) = crossbeam_channel::unbounded::<(SegmentRecord, Instant)>();
        let status = Arc::new(Mutex::new(HashMap::new()));
        let (thread_dir, thread_status) = (dir.to_path_buf(), Arc::clone(&status));
        std::thread::Builder::new()
            .name("mlrl-video".into())
            .spawn(move || render_thread(&thread_dir, rx, &thread_status))?;
        Ok(VideoCache {
            dir: dir.to_path_buf(),
            jobs: tx,
            status,
        })
    }

    /// The path a segment's finished video has.
    pub fn path(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.webm"))
    }

    /// Queues `seg` for rendering unless its video is ready, queued or failed.
    pub fn request(&self, seg: &SegmentRecord) {
        if !matches!(self.status(&seg.id), VideoStatus::Missing) {
            return;
        }
        self.status
            .lock()
            .expect("video status lock")
            .insert(seg.id.clone(), VideoStatus::Queued);
        // The thread only ends if this cache is dropped, so the send succeeds.
        let _ = self.jobs.send((seg.clone(), Instant::now()));
    }

    /// The finished video's path, if it is ready.
    pub fn path_if_ready(&self, id: &str) -> Option<PathBuf> {
        matches!(self.status(id), VideoStatus::Ready).then(|| self.path(id))
    }

    pub fn status(&self, id: &str) -> VideoStatus {
        if !valid_id(id) {
            return VideoStatus::Missing;
        }
        if let Some(s) = self.status.lock().expect("video status lock").get(id) {
            return s.clone();
        }
        if self.path(id).is_file() {
            return VideoStatus::Ready;
        }
        match std::fs::read_to_string(self.dir.join(format!("{id}.error"))) {
            Ok(e) => VideoStatus::Failed(e),
            Err(_) => VideoStatus::Missing,
        }
    }
}

/// The render thread: one (env, renderer) per task, reused across segments.
fn render_thread(
    dir: &Path,
    jobs: crossbeam_channel::Receiver<(SegmentRecord, Instant)>,
    status: &Mutex<HashMap<String, VideoStatus>>,
) {
    let mut renderers: HashMap<String, (Env, Renderer)> = HashMap::new();
    for (seg, asked) in jobs {
        let started = Instant::now();
        let result = render_and_encode(&seg, dir, &mut renderers);
        let state = match result {
            Ok(render_s) => {
                // Query to video: what a person waits for a new segment.
                tracing::info!(
                    "mlrl-rater: video of segment {} ready {:.2} s after it was asked for \
                     ({:.2} s waiting, {render_s:.2} s rendering, {:.2} s encoding)",
                    seg.id,
                    asked.elapsed().as_secs_f64(),
                    (started - asked).as_secs_f64(),
                    started.elapsed().as_secs_f64() - render_s,
                );
                VideoStatus::Ready
            }
            Err(e) => {
                let _ = std::fs::write(dir.join(format!("{}.error", seg.id)), &e);
                tracing::warn!("mlrl-rater: video of segment {}: {e}", seg.id);
                VideoStatus::Failed(e)
            }
        };
        status
            .lock()
            .expect("video status lock")
            .insert(seg.id.clone(), state);
    }
}

fn render_and_encode(
    seg: &SegmentRecord,
    dir: &Path,
    renderers: &mut HashMap<String, (Env, Renderer)>,
) -> Result<f64, String> {
    seg.validate()?;
    let started = Instant::now();
    if !renderers.contains_key(&seg.task) {
        let env = Env::new(&seg.task).map_err(|e| e.to_string())?;
        let renderer = Renderer::new(env.physics(), WIDTH, HEIGHT)?;
        renderers.insert(seg.task.clone(), (env, renderer));
    }
    let (env, renderer) = renderers.get_mut(&seg.task).expect("inserted above");
    let frames = render_frames_with(env, renderer, seg)?;
    let render_s = started.elapsed().as_secs_f64();
    let fps = 1.0 / (env.n_sub_steps() as f64 * env.physics().timestep());
    encode_webm(
        &frames,
        WIDTH,
        HEIGHT,
        fps,
        &dir.join(format!("{}.webm", seg.id)),
    )?;
    Ok(render_s)
}

/// The frames of a segment (RGB, `WIDTH`×`HEIGHT`, one per step), with a
/// fresh renderer: for tests and one-off use; [`VideoCache`] keeps its renderers.
pub fn render_frames(seg: &SegmentRecord) -> Result<Vec<Vec<u8>>, String> {
    seg.validate()?;
    let mut env = Env::new(&seg.task).map_err(|e| e.to_string())?;
    let mut renderer = Renderer::new(env.physics(), WIDTH, HEIGHT)?;
    render_frames_with(&mut env, &mut renderer, seg)
}

fn render_frames_with(
    env: &mut Env,
    renderer: &mut Renderer,
    seg: &SegmentRecord,
) -> Result<Vec<Vec<u8>>, String> {
    let size = env.physics().state_size();
    if seg.state_size != size {
        return Err(format!(
            "state_size = {}: expected {size} for {}",
            seg.state_size, seg.task
        ));
    }
    renderer.render_states(env, &seg.states, default_camera(&seg.task))
}

/// Encodes RGB frames as VP9 WebM at `fps` with `ffmpeg` (which must be on
/// PATH: scripts/setup.sh installs it), via a temporary file renamed to `out`
/// ([`mlrl_actors::render::encode_video`]).
pub fn encode_webm(
    frames: &[Vec<u8>],
    width: usize,
    height: usize,
    fps: f64,
    out: &Path,
) -> Result<(), String> {
    encode_video(frames, width, height, fps, out, VideoFormat::WebM)
}
