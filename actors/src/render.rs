//! Frames of a segment for a rater to look at: MuJoCo's offscreen renderer,
//! headless on the CPU through EGL (Mesa's llvmpipe here; a GPU where the EGL
//! vendor has one), from the segment's physics states.
//!
//! [`Renderer`] wraps `native/render.c`: one EGL context, one `mjvScene` and one
//! `mjrContext` with an offscreen buffer of the frame size. [`render_segment`]
//! restores each `mjSTATE_INTEGRATION` state of a segment into an [`Env`] and
//! renders it. [`write_png`] stores a frame as an (uncompressed) PNG.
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
//! Not here: video encoding, the rating web page, choosing which segments to show.

use crate::mujoco::Physics;
use crate::tasks::Env;
use mujoco_rs::mujoco_c::{mjData as MjData, mjModel as MjModel};
use std::ffi::{c_char, c_int, CStr};
use std::io::Write;
use std::path::Path;
use std::ptr::NonNull;

#[repr(C)]
struct RawRenderer {
    _private: [u8; 0],
}

extern "C" {
    fn mlrl_renderer_new(
        m: *const MjModel,
        width: c_int,
        height: c_int,
        err: *mut c_char,
        err_len: c_int,
    ) -> *mut RawRenderer;
    fn mlrl_renderer_render(
        r: *mut RawRenderer,
        m: *const MjModel,
        d: *mut MjData,
        camera: c_int,
        rgb: *mut u8,
        err: *mut c_char,
        err_len: c_int,
    ) -> c_int;
    fn mlrl_renderer_info(r: *const RawRenderer) -> *const c_char;
    fn mlrl_renderer_free(r: *mut RawRenderer);
}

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

fn message(buf: &[u8]) -> String {
    CStr::from_bytes_until_nul(buf)
        .map(|c| c.to_string_lossy().into_owned())
        .unwrap_or_else(|_| String::from_utf8_lossy(buf).into_owned())
}

/// An offscreen renderer for one model at one frame size. See the module doc
/// for threads and cost.
pub struct Renderer {
    raw: NonNull<RawRenderer>,
    /// The model whose meshes and textures the GL context holds.
    model: *const MjModel,
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Drop for Renderer {
    fn drop(&mut self) {
        // SAFETY: made by mlrl_renderer_new, freed once, on its own thread
        // (Renderer is not Send).
        unsafe { mlrl_renderer_free(self.raw.as_ptr()) }
    }
}

impl Renderer {
    /// A renderer for `physics`'s model with a `width` x `height` offscreen
    /// buffer. Errors (no EGL display, no OpenGL context, a size out of range)
    /// come back as messages; nothing aborts.
    pub fn new(physics: &Physics, width: usize, height: usize) -> Result<Renderer, String> {
        let side = |v: usize| c_int::try_from(v).unwrap_or(c_int::MAX);
        let mut err = vec![0u8; 512];
        // SAFETY: a valid model; `err` is writable for its length.
        let raw = unsafe {
            mlrl_renderer_new(
                physics.raw_model(),
                side(width),
                side(height),
                err.as_mut_ptr().cast(),
                err.len() as c_int,
            )
        };
        let raw = NonNull::new(raw).ok_or_else(|| message(&err))?;
        Ok(Renderer {
            raw,
            model: physics.raw_model(),
            width,
            height,
            rgb: vec![0; width * height * 3],
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }

    /// Which EGL path and OpenGL implementation this renderer runs on, e.g.
    /// "EGL 1.5, device platform (device 0 of 1); OpenGL 4.5 ... llvmpipe ...".
    pub fn info(&self) -> String {
        // SAFETY: a NUL-terminated string inside the live renderer.
        unsafe { CStr::from_ptr(mlrl_renderer_info(self.raw.as_ptr())) }
            .to_string_lossy()
            .into_owned()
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
        let (m, d) = physics.raw();
        let mut err = vec![0u8; 512];
        // SAFETY: model and data are valid and exclusively borrowed; `rgb` holds
        // width * height * 3 bytes, what the renderer writes.
        let status = unsafe {
            mlrl_renderer_render(
                self.raw.as_ptr(),
                m,
                d,
                camera,
                self.rgb.as_mut_ptr(),
                err.as_mut_ptr().cast(),
                err.len() as c_int,
            )
        };
        if status != 0 {
            return Err(message(&err));
        }
        Ok(&self.rgb)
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
