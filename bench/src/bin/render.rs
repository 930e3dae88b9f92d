//! What showing a segment to a rater costs: headless offscreen rendering of a
//! task's physics states (MuJoCo through EGL; Mesa's llvmpipe on a machine
//! without a GPU), per task, at 320x240 through the task's default camera.
//!
//!     cargo run --release -p mlrl-bench --bin render [-- --repeats R --png DIR]
//!
//! Per task: a 50-step random-action segment from a seeded reset, then
//! - `new ms`: making a renderer (EGL context, MuJoCo scene and GL context);
//! - `first ms`: its first frame (Mesa compiles its shaders here);
//! - `ms/frame`, `s/segment`: rendering the 50 states of the segment with
//!   `Renderer::render_states` (restore each state, render, copy), the median
//!   of R passes;
//! - `encode s`: encoding those 50 frames as the web rater's VP9 WebM with
//!   ffmpeg (`mlrl_raters::video::encode_webm`), the median of R passes;
//!   render + encode is what a rater waits for a segment the first time.
//!
//! `--png DIR` also writes the middle frame of each segment through every
//! camera of the model, DIR/{task}-cam{c}.png, to look at. Prints a table,
//! then one JSON line.

use mlrl_actors::render::{default_camera, write_png, Renderer, HEIGHT, WIDTH};
use mlrl_actors::{Env, TASK_NAMES};
use mlrl_bench::{arg, median, num_arg, random_actions};
use mlrl_raters::video::encode_webm;
use mlrl_shared::seeding::{rng, Purpose};
use std::path::PathBuf;
use std::time::Instant;

const SEGMENT: usize = 50;

fn main() {
    let repeats = num_arg("--repeats", 3.0) as usize;
    let png_dir = arg("--png").map(PathBuf::from);
    if let Some(dir) = &png_dir {
        std::fs::create_dir_all(dir).expect("create the --png folder");
    }
    let mut figures = serde_json::Map::new();
    let mut info = String::new();
    println!(
        "{:<18} {:>6} {:>8} {:>9} {:>9} {:>10} {:>9}",
        "task", "camera", "new ms", "first ms", "ms/frame", "s/segment", "encode s"
    );
    let video_dir = std::env::temp_dir().join(format!("mlrl-bench-render-{}", std::process::id()));
    std::fs::create_dir_all(&video_dir).expect("a temporary folder");
    for task in TASK_NAMES {
        let mut env = Env::new(task).expect("task builds");
        let states = segment_states(&mut env);
        let camera = default_camera(task);

        let start = Instant::now();
        let mut renderer = Renderer::new(env.physics(), WIDTH, HEIGHT).expect("renderer");
        let new_ms = start.elapsed().as_secs_f64() * 1e3;
        info = renderer.info();
        let size = env.physics().state_size();
        let start = Instant::now();
        renderer
            .render_states(&mut env, &states[..size], camera)
            .expect("first frame");
        let first_ms = start.elapsed().as_secs_f64() * 1e3;

        let segment_s = median(
            (0..repeats)
                .map(|_| {
                    let start = Instant::now();
                    let frames = renderer
                        .render_states(&mut env, &states, camera)
                        .expect("render");
                    assert_eq!(frames.len(), SEGMENT);
                    start.elapsed().as_secs_f64()
                })
                .collect(),
        );
        let frame_ms = segment_s / SEGMENT as f64 * 1e3;
        let frames = renderer
            .render_states(&mut env, &states, camera)
            .expect("render");
        let fps = 1.0 / (env.n_sub_steps() as f64 * env.physics().timestep());
        let encode_s = median(
            (0..repeats)
                .map(|_| {
                    let start = Instant::now();
                    encode_webm(
                        &frames,
                        WIDTH,
                        HEIGHT,
                        fps,
                        &video_dir.join(format!("{task}.webm")),
                    )
                    .expect("ffmpeg encodes the frames");
                    start.elapsed().as_secs_f64()
                })
                .collect(),
        );
        println!(
            "{task:<18} {camera:>6} {new_ms:>8.0} {first_ms:>9.0} {frame_ms:>9.1} {segment_s:>10.2} {encode_s:>9.2}"
        );
        figures.insert(
            task.to_string(),
            serde_json::json!({
                "camera": camera,
                "new_renderer_ms": new_ms.round(),
                "first_frame_ms": first_ms.round(),
                "ms_per_frame": (frame_ms * 10.0).round() / 10.0,
                "s_per_segment": (segment_s * 1000.0).round() / 1000.0,
                "encode_s": (encode_s * 1000.0).round() / 1000.0,
            }),
        );
        if let Some(dir) = &png_dir {
            write_cameras(&mut renderer, &mut env, &states, dir);
        }
    }
    let _ = std::fs::remove_dir_all(&video_dir);
    println!("renderer: {info}");
    let summary = serde_json::json!({
        "bench": "render",
        "width": WIDTH,
        "height": HEIGHT,
        "segment_steps": SEGMENT,
        "repeats": repeats,
        "renderer": info,
        "tasks": figures,
    });
    println!("{summary}");
}

/// The states after each of `SEGMENT` random-action steps from a seeded reset
/// (flat, `SEGMENT` x `state_size`).
fn segment_states(env: &mut Env) -> Vec<f64> {
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(&mut rng(0, Purpose::EnvInit(0)), &mut obs);
    let actions = random_actions(env, SEGMENT, &mut rng(0, Purpose::Actions(0)));
    let mut states = Vec::new();
    for action in &actions {
        env.step(action, &mut obs);
        states.extend(env.physics().state());
    }
    states
}

fn write_cameras(renderer: &mut Renderer, env: &mut Env, states: &[f64], dir: &std::path::Path) {
    let size = env.physics().state_size();
    let middle = &states[SEGMENT / 2 * size..(SEGMENT / 2 + 1) * size];
    for camera in 0.. {
        match renderer.render_states(env, middle, camera) {
            Ok(frames) => {
                let path = dir.join(format!("{}-cam{camera}.png", env.name()));
                write_png(&path, &frames[0], WIDTH, HEIGHT).expect("write png");
            }
            Err(_) => break, // past the model's last camera
        }
    }
}
