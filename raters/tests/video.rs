//! Segment videos: rendered frames are not blank and change along a moving
//! segment; the cache renders a segment once into a complete WebM of one
//! frame per step. Prints the time a segment takes to render and encode.

use mlrl_actors::record::{record_segments, RecordPolicy};
use mlrl_raters::video::{encode_webm, render_frames, VideoCache, VideoStatus};
use std::time::{Duration, Instant};

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("mlrl-video-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Mean absolute difference per byte of two frames.
fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).abs())
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn frames_are_not_blank_and_differ_along_a_moving_segment() {
    // Random actions on walker-walk: the walker falls, so its pose changes.
    let seg = &record_segments("walker-walk", RecordPolicy::Random, 1, 50, 0).unwrap()[0];
    let start = Instant::now();
    let frames = render_frames(seg).unwrap();
    eprintln!(
        "walker-walk: 50 frames rendered in {:.2} s",
        start.elapsed().as_secs_f64()
    );
    assert_eq!(frames.len(), 50);
    for (i, f) in frames.iter().enumerate() {
        let mean = f.iter().map(|&b| b as f64).sum::<f64>() / f.len() as f64;
        let var = f.iter().map(|&b| (b as f64 - mean).powi(2)).sum::<f64>() / f.len() as f64;
        assert!(
            var > 100.0,
            "frame {i} is (nearly) uniform: variance {var:.1}"
        );
    }
    let change = mean_abs_diff(&frames[0], &frames[49]);
    assert!(
        change > 0.5,
        "first and last frame differ by only {change:.3} per byte"
    );
    let steps: Vec<f64> = frames
        .windows(2)
        .map(|w| mean_abs_diff(&w[0], &w[1]))
        .collect();
    assert!(steps.iter().filter(|&&d| d > 0.0).count() > 40, "{steps:?}");
}

#[test]
fn the_cache_renders_each_segment_once_into_a_complete_webm() {
    let dir = temp_dir("cache");
    let segs = record_segments("cartpole-balance", RecordPolicy::Random, 2, 50, 1).unwrap();
    let cache = VideoCache::new(&dir).unwrap();
    assert_eq!(cache.status(&segs[0].id), VideoStatus::Missing);
    let start = Instant::now();
    for s in &segs {
        cache.request(s);
        cache.request(s); // a second request queues nothing
    }
    while segs
        .iter()
        .any(|s| cache.status(&s.id) == VideoStatus::Queued)
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "videos not ready after 60 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    eprintln!(
        "cartpole-balance: 2 segments of 50 steps rendered and encoded in {:.2} s",
        start.elapsed().as_secs_f64()
    );
    for s in &segs {
        assert_eq!(cache.status(&s.id), VideoStatus::Ready);
        let path = cache.path_if_ready(&s.id).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            &bytes[..4],
            &[0x1a, 0x45, 0xdf, 0xa3],
            "an EBML (WebM) header"
        );
        // ffprobe counts the frames: one per step.
        let out = std::process::Command::new("ffprobe")
            .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
            .args([
                "-show_entries",
                "stream=nb_read_frames,width,height,codec_name",
            ])
            .args(["-of", "csv=p=0"])
            .arg(&path)
            .output()
            .expect("ffprobe (installed with ffmpeg by scripts/setup.sh)");
        let text = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            text.trim(),
            "vp9,320,240,50",
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // No temporary files are left, and a new cache finds the videos on disk.
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
    drop(cache);
    let reopened = VideoCache::new(&dir).unwrap();
    assert_eq!(reopened.status(&segs[1].id), VideoStatus::Ready);
    assert_eq!(reopened.status("../etc/passwd"), VideoStatus::Missing);
}

#[test]
fn a_broken_segment_fails_with_why_and_bad_frames_are_refused() {
    let dir = temp_dir("broken");
    let mut seg = record_segments("cartpole-balance", RecordPolicy::Zero, 1, 5, 0)
        .unwrap()
        .remove(0);
    seg.state_size += 1;
    seg.states.extend([0.0; 5]);
    let cache = VideoCache::new(&dir).unwrap();
    cache.request(&seg);
    let start = Instant::now();
    while cache.status(&seg.id) == VideoStatus::Queued {
        assert!(start.elapsed() < Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(10));
    }
    match cache.status(&seg.id) {
        VideoStatus::Failed(e) => assert!(e.contains("state_size = "), "{e}"),
        other => panic!("expected a failure, got {other:?}"),
    }
    assert!(cache.path_if_ready(&seg.id).is_none());
    let err = encode_webm(&[vec![0; 10]], 320, 240, 50.0, &dir.join("x.webm")).unwrap_err();
    assert!(err.contains("10 bytes"), "{err}");
}
