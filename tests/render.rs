//! Frames for raters (`mlrl_actors::render`), headless through EGL: frames of a
//! moving segment show the robot and change with it, the same state gives the
//! same frame (in any order, on any thread), frames match dm_control's own
//! `Physics.render` of the same state, and bad requests are errors, not crashes.

mod common;
use common::*;
use mlrl_actors::render::{default_camera, render_segment, Renderer, HEIGHT, WIDTH};
use mlrl_actors::Env;
use mlrl_shared::seeding::{rng, Purpose};
use rand::Rng as _;

const PIXELS: usize = WIDTH * HEIGHT;

/// The states after each of `steps` random-action steps from a seeded reset,
/// flat (`steps` x `state_size`).
fn random_segment(env: &mut Env, steps: usize, seed: u64) -> Vec<f64> {
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(&mut rng(seed, Purpose::EnvInit(0)), &mut obs);
    let mut act = rng(seed, Purpose::Actions(0));
    let (low, high) = env.action_bounds();
    let (low, high) = (low.to_vec(), high.to_vec());
    let mut states = Vec::new();
    for _ in 0..steps {
        let action: Vec<f64> = low
            .iter()
            .zip(&high)
            .map(|(&l, &h)| act.gen_range(l..h))
            .collect();
        env.step(&action, &mut obs);
        states.extend(env.physics().state());
    }
    states
}

/// Pixels whose colour differs between two frames.
fn differing_pixels(a: &[u8], b: &[u8]) -> usize {
    a.chunks_exact(3)
        .zip(b.chunks_exact(3))
        .filter(|(p, q)| p != q)
        .count()
}

/// Pixels of the robots' orange "self" material (rgb .7 .5 .3 in the suite's
/// common/materials.xml, lit and shaded): red well above blue. The skybox,
/// floor and rails are blue or grey, so these pixels are the robot.
fn robot_pixels(frame: &[u8]) -> usize {
    frame
        .chunks_exact(3)
        .filter(|p| i32::from(p[0]) - i32::from(p[2]) > 60)
        .count()
}

fn distinct_colours(frame: &[u8]) -> usize {
    let mut colours: Vec<[u8; 3]> = frame.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    colours.sort_unstable();
    colours.dedup();
    colours.len()
}

fn check_moving_segment(task: &str) {
    let mut env = Env::new(task).unwrap();
    let steps = 20;
    let states = random_segment(&mut env, steps, 3);
    let camera = default_camera(task);
    let frames = render_segment(&mut env, &states, camera, WIDTH, HEIGHT).unwrap();
    assert_eq!(frames.len(), steps);
    for (i, frame) in frames.iter().enumerate() {
        assert_eq!(frame.len(), PIXELS * 3);
        // Not blank: a cleared or single-colour frame has 1 colour; the
        // skybox, floor and shaded robot give about 4000 here.
        let colours = distinct_colours(frame);
        assert!(colours > 1000, "{task} frame {i}: only {colours} colours");
        // The robot is in view: through each task's default camera it covers
        // 3% (quadruped) to 5% (walker) of the frame or more; 1% leaves margin.
        let robot = robot_pixels(frame);
        assert!(
            robot > PIXELS / 100,
            "{task} frame {i}: {robot} robot pixels"
        );
    }
    // The robot moves every step under random torques and the camera tracks
    // its centre of mass, and rendering is deterministic (tested below): here
    // consecutive frames differ in 15% (walker) to 27% (quadruped) of their
    // pixels or more. A stale scene would give 0; 1% (768 pixels) leaves margin.
    for (i, pair) in frames.windows(2).enumerate() {
        let n = differing_pixels(&pair[0], &pair[1]);
        assert!(
            n > PIXELS / 100,
            "{task}: frames {i} and {} differ in {n} pixels",
            i + 1
        );
    }
    // Each frame belongs to its own state: rendering the states backwards
    // gives the frames backwards (a renderer a frame late would not).
    let size = env.physics().state_size();
    let reversed: Vec<f64> = states.chunks_exact(size).rev().flatten().copied().collect();
    let mut backwards = render_segment(&mut env, &reversed, camera, WIDTH, HEIGHT).unwrap();
    backwards.reverse();
    assert!(
        backwards == frames,
        "{task}: frames depend on the order of the states"
    );
}

#[test]
fn walker_walk_frames_show_the_walker_and_follow_its_motion() {
    check_moving_segment("walker-walk");
}

#[test]
fn quadruped_walk_frames_show_the_quadruped_and_follow_its_motion() {
    check_moving_segment("quadruped-walk");
}

#[test]
fn the_same_state_renders_the_same_frame_on_any_renderer_and_thread() {
    let mut env = Env::new("cheetah-run").unwrap();
    let states = random_segment(&mut env, 5, 1);
    let size = env.physics().state_size();
    let mut renderer = Renderer::new(env.physics(), WIDTH, HEIGHT).unwrap();
    let (first, last) = (&states[..size], &states[4 * size..]);
    let a = renderer.render_states(&mut env, first, 0).unwrap();
    let between = renderer.render_states(&mut env, last, 0).unwrap();
    let b = renderer.render_states(&mut env, first, 0).unwrap();
    assert!(a == b, "one state, two frames");
    assert!(a != between, "two states, one frame");
    // Two live renderers on one thread, used in turn, each with its context.
    let mut second = Renderer::new(env.physics(), WIDTH, HEIGHT).unwrap();
    assert!(second.render_states(&mut env, first, 0).unwrap() == a);
    assert!(renderer.render_states(&mut env, last, 0).unwrap() == between);
    drop(second);
    assert!(renderer.render_states(&mut env, first, 0).unwrap() == a);
    // Renderers are per thread: one on another thread gives the same frame.
    let other = std::thread::scope(|s| {
        s.spawn(|| {
            let mut env = Env::new("cheetah-run").unwrap();
            render_segment(&mut env, first, 0, WIDTH, HEIGHT).unwrap()
        })
        .join()
        .unwrap()
    });
    assert!(other == a, "another thread's renderer draws differently");
}

#[test]
fn frames_match_dm_control_physics_render() {
    // dm_control renders a post-reset-and-10-steps state of each task at
    // 320x240 through the same camera (MUJOCO_GL=egl, the same libmujoco and
    // Mesa); we restore its state and render it.
    let dir = scratch("render-dm_control");
    let script = r#"
import json, sys
import mujoco, numpy as np
from dm_control import suite
out, tasks = sys.argv[1], json.loads(sys.argv[2])
states = {}
for name, camera in tasks.items():
    domain, task = name.split("-")
    env = suite.load(domain, task, task_kwargs={"random": 0})
    env.reset()
    rng = np.random.RandomState(0)
    spec = env.action_spec()
    for _ in range(10):
        env.step(rng.uniform(spec.minimum, spec.maximum))
    p = env.physics
    kind = mujoco.mjtState.mjSTATE_INTEGRATION
    s = np.empty(mujoco.mj_stateSize(p.model.ptr, kind))
    mujoco.mj_getState(p.model.ptr, p.data.ptr, s, kind)
    states[name] = s.tolist()
    p.render(height=240, width=320, camera_id=camera).tofile(f"{out}/{name}.rgb")
json.dump(states, open(f"{out}/states.json", "w"))
"#;
    let tasks = ["walker-walk", "finger-spin", "quadruped-walk"];
    let cameras: serde_json::Map<String, serde_json::Value> = tasks
        .iter()
        .map(|t| (t.to_string(), default_camera(t).into()))
        .collect();
    let out = std::process::Command::new(python())
        .env("MUJOCO_GL", "egl")
        .args(["-c", script, dir.to_str().unwrap()])
        .arg(serde_json::Value::Object(cameras).to_string())
        .output()
        .expect("start python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let states = read_json(&dir.join("states.json"));
    for task in tasks {
        let theirs = std::fs::read(dir.join(format!("{task}.rgb"))).unwrap();
        let state: Vec<f64> = states[task]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let mut env = Env::new(task).unwrap();
        let ours = render_segment(&mut env, &state, default_camera(task), WIDTH, HEIGHT).unwrap();
        let n = differing_pixels(&ours[0], &theirs);
        let worst = ours[0]
            .iter()
            .zip(&theirs)
            .map(|(a, b)| a.abs_diff(*b))
            .max()
            .unwrap();
        eprintln!("{task}: {n} pixels differ, worst channel difference {worst}");
        assert_eq!(n, 0, "{task}: {n} pixels differ from dm_control's frame");
    }
}

#[test]
fn bad_requests_are_errors_not_crashes() {
    let mut env = Env::new("cartpole-balance").unwrap();
    for (w, h) in [(0, 240), (320, 0), (100_000, 240), (320, usize::MAX)] {
        let err = Renderer::new(env.physics(), w, h).err();
        assert!(
            err.as_deref().is_some_and(|e| e.contains("frame size")),
            "{w}x{h}: {err:?}"
        );
    }
    let mut renderer = Renderer::new(env.physics(), 64, 48).unwrap();
    assert!(renderer.info().contains("EGL"), "{}", renderer.info());
    // cartpole has two fixed cameras: 0 and 1; -1 is the free camera.
    for camera in [2, -2] {
        let err = renderer.render(env.physics_mut(), camera).unwrap_err();
        assert!(err.contains(&format!("camera {camera}")), "{err}");
    }
    assert_eq!(
        renderer.render(env.physics_mut(), -1).unwrap().len(),
        64 * 48 * 3
    );
    let mut other = Env::new("cartpole-balance").unwrap();
    let err = renderer.render(other.physics_mut(), 0).unwrap_err();
    assert!(err.contains("another Physics"), "{err}");
    let size = env.physics().state_size();
    let err = renderer
        .render_states(&mut env, &vec![0.0; size + 1], 0)
        .unwrap_err();
    assert!(err.contains("whole number"), "{err}");
}

#[test]
fn no_egl_display_is_an_error_not_a_crash() {
    // The EGL display is opened once per process, so the failing case runs in
    // a child: this test binary again, with glvnd pointed at no EGL vendor.
    const CHILD: &str = "MLRL_RENDER_TEST_NO_EGL";
    if std::env::var_os(CHILD).is_some() {
        let env = Env::new("cartpole-balance").unwrap();
        let err = Renderer::new(env.physics(), WIDTH, HEIGHT).err();
        assert!(
            err.as_deref().is_some_and(|e| e.contains("no EGL display")),
            "{err:?}"
        );
        return;
    }
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "no_egl_display_is_an_error_not_a_crash"])
        .env(CHILD, "1")
        .env(
            "__EGL_VENDOR_LIBRARY_FILENAMES",
            "/nonexistent/egl_vendor.json",
        )
        .output()
        .expect("start the test binary");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "child: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
