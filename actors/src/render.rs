//! Frames of a segment for a rater to look at: MuJoCo's offscreen renderer,
//! headless on the CPU through EGL (Mesa's llvmpipe here; a GPU where the EGL
//! vendor has one), from the segment's physics states.
//!
//! [`Renderer`] wraps mujoco-rs's `MjRenderer` (an EGL device context made by
//! glutin, one `mjvScene` and one `mjrContext`) set up as dm_control's
//! `Physics.render` is: the scene sized by dm_control's estimate, MuJoCo's
//! default visualisation options, and an offscreen buffer of exactly the frame
//! size. [`render_segment`] restores each `mjSTATE_INTEGRATION` state of a
//! segment into an [`Env`] and renders it. [`write_png`] stores a frame as an
//! (uncompressed) PNG.
//!
//! Threads: a renderer's EGL context is bound to the thread that made it, so
//! [`Renderer`] is neither `Send` nor `Sync`; make one per rendering thread.
//! Processes: Mesa's libLLVM has crashed processes that also load a CUDA build
//! of libtorch, so render only where libtorch is never loaded (actors, raters),
//! never in the learner.
//!
//! Cost on this project's 2-core VM (llvmpipe, 320x240, `cargo run --release
//! -p mlrl-bench --bin render`): 0.2-0.5 s to make a renderer, 0.1-0.4 s more
//! for its first frame (Mesa compiles shaders), then 22-50 ms a frame: 1.1-2.5 s
//! for a 50-step segment (quadruped slowest). Shadows are about half of a
//! frame's cost; they stay on, as in dm_control's frames.
//!
//! [`encode_video`] pipes frames to `ffmpeg` (WebM for the rating page, MP4
//! for `mlrl rollout --video`).
//!
//! Not here: the rating web page, choosing which segments to show.

use crate::mujoco::Physics;
use crate::tasks::Env;
use mujoco_rs::mujoco_c::mjModel;
use mujoco_rs::renderer::MjRenderer;
use mujoco_rs::wrappers::MjvCamera;
use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

/// Larger frames than this are refused before any allocation: a rater sees
/// 320x240, and an 8192^2 buffer with 4x multisampling is already ~2 GB.
const MAX_SIDE: usize = 8192;

/// The frame size raters see: dm_control's `Physics.render` default.
pub const WIDTH: usize = 320;
pub const HEIGHT: usize = 240;

/// The camera each task is shown through (a fixed camera id of its model).
/// dm_control's own suite rendering and the pixel-based literature (PlaNet,
/// DrQ) use camera 0 for these domains and camera 2 for quadruped:
/// - cartpole `fixed`: the whole rail, from the front;
/// - ball_in_cup `cam0`, finger `cam0`: the whole (fixed) workspace;
/// - cheetah `side`, walker `side`: side views that track the centre of mass;
/// - quadruped `y` (2): tracks the torso from behind-left and above, all four
///   legs in view (`global`, camera 0, is too far for 320x240).
pub fn default_camera(task: &str) -> i32 {
    if task.starts_with("quadruped") {
        2
    } else {
        0
    }
}

/// dm_control's `_estimate_max_renderable_geoms`, at least 1000 (its MjvScene).
fn max_geom(m: &mjModel) -> usize {
    let frames = m.nbody.max(m.ngeom).max(m.nsite).max(m.ncam).max(m.nlight);
    let n = 3 * frames
        + 4 * m.ngeom
        + 3 * m.nbody
        + m.nsite
        + m.ntendon
        + m.njnt
        + m.nu
        + m.nskin
        + m.ncam
        + m.nlight;
    (n as usize).max(1000)
}

/// An offscreen renderer for one model at one frame size. See the module doc
/// for threads and cost.
pub struct Renderer {
    inner: MjRenderer,
    /// The model whose meshes and textures the GL context holds.
    model: *const mjModel,
    ncam: i32,
    width: usize,
    height: usize,
}

impl Renderer {
    /// A renderer for `physics`'s model with a `width` x `height` offscreen
    /// buffer. Errors (no EGL display, no OpenGL context, a size out of range)
    /// come back as messages; nothing aborts.
    pub fn new(physics: &Physics, width: usize, height: usize) -> Result<Renderer, String> {
        if !(1..=MAX_SIDE).contains(&width) || !(1..=MAX_SIDE).contains(&height) {
            return Err(format!(
                "frame size {width}x{height}: each side must be in 1..={MAX_SIDE}"
            ));
        }
        // The model's offscreen size (vis.global.offwidth/offheight, 640x480 in
        // the suite) sizes the renderer's buffer: a copy of the model with
        // exactly the frame's size makes the context (same meshes, textures).
        let mut model = physics.model().clone();
        model.vis_mut().global.offwidth = width as i32;
        model.vis_mut().global.offheight = height as i32;
        let m = physics.model().ffi();
        let inner = MjRenderer::builder()
            .width(width as u32)
            .height(height as u32)
            .num_visual_internal_geom((max_geom(m) - m.ngeom as usize) as u32)
            .rgb(true)
            .depth(false)
            .build(&model)
            .map_err(|e| {
                format!("no EGL display could be initialised, or no OpenGL context made: {e}")
            })?;
        Ok(Renderer {
            inner,
            model: physics.raw_model(),
            ncam: m.ncam as i32,
            width,
            height,
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }

    /// Which path this renderer runs on: mujoco-rs's offscreen renderer, an
    /// EGL device context.
    pub fn info(&self) -> String {
        "mujoco-rs MjRenderer; EGL device platform (glutin)".to_string()
    }

    /// Renders `physics` as it is now through `camera` (-1: MuJoCo's free
    /// camera; 0.. the model's fixed cameras): RGB bytes, rows top to bottom,
    /// `width * height * 3` long. The kinematics must be current for the state
    /// (after `Env::reset`, `Env::step`, `Env::restore_reset_state` they are).
    /// `physics` must be the one the renderer was made for.
    pub fn render(&mut self, physics: &mut Physics, camera: i32) -> Result<&[u8], String> {
        if physics.raw_model() != self.model {
            return Err(
                "this renderer was made for another Physics (its model's meshes and \
                        textures live in the renderer's GL context)"
                    .to_string(),
            );
        }
        if camera < -1 || camera >= self.ncam {
            return Err(format!(
                "camera {camera}: the model has fixed cameras 0..{} (or -1, the free camera)",
                self.ncam - 1
            ));
        }
        let cam = if camera == -1 {
            MjvCamera::new_free(physics.model())
        } else {
            MjvCamera::new_fixed(camera as usize)
        };
        self.inner.set_camera(cam);
        self.inner
            .sync_data(physics.data_mut())
            .map_err(|e| format!("updating the scene: {e}"))?;
        self.inner.render().map_err(|e| format!("rendering: {e}"))?;
        self.inner
            .rgb_flat()
            .ok_or_else(|| "the renderer has no RGB buffer".to_string())
    }

    /// Renders each state of `states` (L x `state_size`, row-major, each an
    /// `mjSTATE_INTEGRATION` vector) after restoring it into `env` with
    /// [`Env::restore_reset_state`]. `env` is scratch: it is left at the last
    /// state with its episode clock at 0.
    pub fn render_states(
        &mut self,
        env: &mut Env,
        states: &[f64],
        camera: i32,
    ) -> Result<Vec<Vec<u8>>, String> {
        let size = env.physics().state_size();
        if !states.chunks_exact(size).remainder().is_empty() {
            return Err(format!(
                "states: {} values is not a whole number of {}-value states of {}",
                states.len(),
                size,
                env.name()
            ));
        }
        let mut obs = vec![0.0; env.obs_dim()];
        states
            .chunks_exact(size)
            .map(|state| {
                env.restore_reset_state(state, &mut obs);
                self.render(env.physics_mut(), camera).map(<[u8]>::to_vec)
            })
            .collect()
    }
}

/// The frames of a segment: a fresh `width` x `height` renderer for `env`'s
/// model, then [`Renderer::render_states`]. To render many segments, keep one
/// [`Renderer`] instead: making one costs far more than a frame.
pub fn render_segment(
    env: &mut Env,
    states: &[f64],
    camera: i32,
    width: usize,
    height: usize,
) -> Result<Vec<Vec<u8>>, String> {
    Renderer::new(env.physics(), width, height)?.render_states(env, states, camera)
}

/// Writes an RGB frame (rows top to bottom) as a PNG file; see [`encode_png`].
pub fn write_png(path: &Path, rgb: &[u8], width: usize, height: usize) -> std::io::Result<()> {
    std::fs::File::create(path)?.write_all(&encode_png(rgb, width, height))
}

/// An RGB frame (`width * height * 3` bytes, rows top to bottom) as a PNG:
/// 8-bit truecolour, each row unfiltered, the zlib stream in stored (not
/// compressed) blocks — about 230 kB for 320x240, and no compression crate.
pub fn encode_png(rgb: &[u8], width: usize, height: usize) -> Vec<u8> {
    assert_eq!(
        rgb.len(),
        width * height * 3,
        "rgb length for {width}x{height}"
    );
    let (w, h) = (
        u32::try_from(width).expect("PNG width fits u32"),
        u32::try_from(height).expect("PNG height fits u32"),
    );
    let mut raw = Vec::with_capacity(height * (1 + 3 * width));
    for row in rgb.chunks_exact(3 * width.max(1)).take(height) {
        raw.push(0); // filter type 0: none
        raw.extend_from_slice(row);
    }
    let mut zlib = vec![0x78, 0x01]; // deflate, 32 KiB window, no preset dictionary
    let blocks: Vec<&[u8]> = raw.chunks(65535).collect();
    for (i, block) in blocks.iter().enumerate() {
        let len = block.len() as u16;
        zlib.push(u8::from(i + 1 == blocks.len())); // BFINAL, BTYPE 00 (stored)
        zlib.extend_from_slice(&len.to_le_bytes());
        zlib.extend_from_slice(&(!len).to_le_bytes());
        zlib.extend_from_slice(block);
    }
    if blocks.is_empty() {
        zlib.extend_from_slice(&[1, 0, 0, 0xff, 0xff]);
    }
    zlib.extend_from_slice(&adler32(&raw).to_be_bytes());

    let mut ihdr = Vec::with_capacity(13);
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]); // 8 bits, RGB, deflate, adaptive filters, no interlace
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    for (kind, data) in [
        (b"IHDR", &ihdr[..]),
        (b"IDAT", &zlib[..]),
        (b"IEND", &[][..]),
    ] {
        png.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let start = png.len();
        png.extend_from_slice(kind);
        png.extend_from_slice(data);
        let crc = crc32(&png[start..]);
        png.extend_from_slice(&crc.to_be_bytes());
    }
    png
}

/// CRC-32 (ISO-HDLC, PNG's chunk checksum), bitwise.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = (crc >> 1) ^ (0xEDB8_8320 & (crc & 1).wrapping_neg());
        }
    }
    !crc
}

/// Adler-32 (zlib's stream checksum).
fn adler32(bytes: &[u8]) -> u32 {
    let (mut a, mut b) = (1u32, 0u32);
    for chunk in bytes.chunks(5552) {
        for &x in chunk {
            a += u32::from(x);
            b += a;
        }
        a %= 65521;
        b %= 65521;
    }
    (b << 16) | a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksums_match_their_published_check_values() {
        // The CRC catalogue's check value for CRC-32/ISO-HDLC, and Adler-32 of
        // "Wikipedia" (the worked example in the Adler-32 article).
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(adler32(b"Wikipedia"), 0x11E6_0398);
        // Past one 5552-byte reduction chunk: 70000 x 0xff by the definition.
        let long = vec![0xffu8; 70000];
        let (mut a, mut b) = (1u64, 0u64);
        for &x in &long {
            a = (a + u64::from(x)) % 65521;
            b = (b + a) % 65521;
        }
        assert_eq!(adler32(&long), ((b << 16) | a) as u32);
    }

    /// Reads back what `encode_png` writes (stored blocks only), checking every
    /// length, CRC and the Adler-32, and returns (width, height, rgb).
    fn decode_stored_png(png: &[u8]) -> (usize, usize, Vec<u8>) {
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let (mut at, mut chunks) = (8, Vec::new());
        while at < png.len() {
            let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
            let body = &png[at + 4..at + 8 + len];
            let crc = u32::from_be_bytes(png[at + 8 + len..at + 12 + len].try_into().unwrap());
            assert_eq!(crc32(body), crc, "chunk CRC");
            chunks.push((body[..4].to_vec(), body[4..].to_vec()));
            at += 12 + len;
        }
        let kinds: Vec<&[u8]> = chunks.iter().map(|(k, _)| &k[..]).collect();
        assert_eq!(kinds, [&b"IHDR"[..], b"IDAT", b"IEND"]);
        let ihdr = &chunks[0].1;
        let w = u32::from_be_bytes(ihdr[0..4].try_into().unwrap()) as usize;
        let h = u32::from_be_bytes(ihdr[4..8].try_into().unwrap()) as usize;
        assert_eq!(&ihdr[8..], [8, 2, 0, 0, 0]);
        let z = &chunks[1].1;
        assert_eq!(&z[..2], [0x78, 0x01]);
        assert_eq!(
            (u16::from(z[0]) << 8 | u16::from(z[1])) % 31,
            0,
            "zlib FCHECK"
        );
        let (mut at, mut raw) = (2, Vec::new());
        loop {
            let last = z[at] & 1 == 1;
            assert_eq!(z[at] >> 1, 0, "stored block");
            let len = u16::from_le_bytes([z[at + 1], z[at + 2]]);
            let nlen = u16::from_le_bytes([z[at + 3], z[at + 4]]);
            assert_eq!(len, !nlen);
            raw.extend_from_slice(&z[at + 5..at + 5 + len as usize]);
            at += 5 + len as usize;
            if last {
                break;
            }
        }
        assert_eq!(
            u32::from_be_bytes(z[at..at + 4].try_into().unwrap()),
            adler32(&raw)
        );
        assert_eq!(at + 4, z.len());
        let mut rgb = Vec::new();
        for row in raw.chunks_exact(1 + 3 * w) {
            assert_eq!(row[0], 0, "filter none");
            rgb.extend_from_slice(&row[1..]);
        }
        (w, h, rgb)
    }

    #[test]
    fn png_round_trips_a_frame_over_several_stored_blocks() {
        // 320x240 RGB is 230 640 bytes of rows: four stored blocks.
        let (w, h) = (320, 240);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
        let (dw, dh, back) = decode_stored_png(&encode_png(&rgb, w, h));
        assert_eq!((dw, dh), (w, h));
        assert_eq!(back, rgb);
    }

    #[test]
    fn png_of_a_tiny_frame_is_exact() {
        let (w, h, back) = decode_stored_png(&encode_png(&[1, 2, 3, 4, 5, 6], 1, 2));
        assert_eq!((w, h, back), (1, 2, vec![1, 2, 3, 4, 5, 6]));
    }
}

/// A video container and codec for [`encode_video`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoFormat {
    /// VP9 in WebM, for browsers (the rating page), tuned for speed.
    WebM,
    /// H.264 in MP4, what video players and papers' supplements take.
    Mp4,
}

/// Encodes RGB frames (`width * height * 3` bytes each) at `fps` into `out`
/// with `ffmpeg` (which must be on PATH: `scripts/setup.sh test` installs
/// it), through a temporary file renamed to `out`, so a file of that name is
/// always complete.
pub fn encode_video(
    frames: &[Vec<u8>],
    width: usize,
    height: usize,
    fps: f64,
    out: &Path,
    format: VideoFormat,
) -> Result<(), String> {
    let (codec, container, part): (&[&str], &str, &str) = match format {
        VideoFormat::WebM => (
            &[
                "-c:v",
                "libvpx-vp9",
                "-b:v",
                "0",
                "-crf",
                "33",
                "-deadline",
                "realtime",
                "-cpu-used",
                "8",
                "-row-mt",
                "1",
            ],
            "webm",
            "webm.part",
        ),
        VideoFormat::Mp4 => (
            &["-c:v", "libx264", "-preset", "veryfast", "-crf", "23"],
            "mp4",
            "mp4.part",
        ),
    };
    let tmp = out.with_extension(part);
    let mut child = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-y"])
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
        .args(["-s", &format!("{width}x{height}"), "-r", &format!("{fps}")])
        .args(["-i", "-", "-an"])
        .args(codec)
        .args(["-pix_fmt", "yuv420p", "-f", container])
        .arg(&tmp)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start ffmpeg (run scripts/setup.sh to install it): {e}"))?;
    {
        let mut stdin = child.stdin.take().expect("piped stdin");
        for frame in frames {
            if frame.len() != width * height * 3 {
                let _ = child.kill();
                return Err(format!(
                    "a frame of {} bytes is not {width}x{height} RGB",
                    frame.len()
                ));
            }
            if let Err(e) = stdin.write_all(frame) {
                let _ = child.kill();
                return Err(format!("writing frames to ffmpeg: {e}"));
            }
        }
    }
    let output = child
        .wait_with_output()
        .map_err(|e| format!("waiting for ffmpeg: {e}"))?;
    if !output.status.success() {
        let _ = std::fs::remove_file(&tmp);
        return Err(format!(
            "ffmpeg failed ({}): {}",
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        ));
    }
    std::fs::rename(&tmp, out).map_err(|e| format!("renaming {}: {e}", tmp.display()))
}
