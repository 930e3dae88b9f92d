//! Tests of [`super`]: axes, and what the SVG holds for given panels.

use super::*;

fn point(env_steps: u64, mean: f64, se: Option<f64>) -> CurvePoint {
    CurvePoint {
        env_steps,
        seeds: 3,
        mean,
        se,
    }
}

#[test]
fn nice_axes_and_labels() {
    let a = nice_axis(0.0, 930.0, 5.0);
    assert_eq!((a.lo, a.hi, a.step), (0.0, 1000.0, 200.0));
    assert_eq!(a.ticks, [0.0, 200.0, 400.0, 600.0, 800.0, 1000.0]);
    let x = nice_axis(0.0, 4e6, 5.0);
    assert_eq!((x.step, x.ticks.len()), (1e6, 5));
    assert_eq!(tick_label(2e6, &x), "2M");
    let x = nice_axis(0.0, 2.5e6, 5.0);
    assert_eq!(x.step, 5e5);
    assert_eq!(tick_label(1.5e6, &x), "1.5M");
    assert_eq!(tick_label(0.0, &x), "0");
    let k = nice_axis(0.0, 25_000.0, 5.0);
    assert_eq!((k.step, tick_label(15_000.0, &k)), (5_000.0, "15k".into()));
    let small = nice_axis(-0.3, 0.7, 5.0);
    assert_eq!(small.step, 0.2);
    assert_eq!(tick_label(small.ticks[1], &small), "-0.2");
    let flat = nice_axis(0.0, 0.0, 5.0); // widened to [−1, 1]
    assert_eq!((flat.lo, flat.hi), (-1.0, 1.0));
}

#[test]
fn one_polyline_and_band_per_algorithm() {
    let panel = Panel {
        title: "walker-walk, n = 4".into(),
        lines: vec![
            Line {
                algorithm: Algorithm::Rbrl,
                floor: false,
                seeds: 3,
                points: vec![point(0, 10.0, Some(2.0)), point(100, 50.0, Some(5.0))],
            },
            Line {
                algorithm: Algorithm::Ppo,
                floor: false,
                seeds: 1,
                points: vec![point(0, 20.0, None), point(100, 90.0, None)],
            },
            Line {
                algorithm: Algorithm::Random,
                floor: false,
                seeds: 2,
                points: vec![point(100, 5.0, Some(1.0))],
            },
        ],
    };
    let svg = figure(&panel);
    assert_eq!((svg.width, svg.height), (760, 440));
    let t = &svg.text;
    assert!(t.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"760\""));
    assert!(t.contains("font-family=\"DejaVu Sans, sans-serif\""));
    assert!(t.contains(">walker-walk, n = 4</text>"));
    assert_eq!(t.matches("<polyline class=\"mean\"").count(), 2);
    assert_eq!(
        t.matches("<circle class=\"mean\" data-algorithm=\"random\"")
            .count(),
        1
    );
    // Bands where there is an SE: RbRL and the random dot, not PPO (one seed).
    assert_eq!(t.matches("<polygon class=\"band\"").count(), 2);
    assert!(t.contains("<polygon class=\"band\" data-algorithm=\"rbrl\""));
    assert!(t.contains(
        "stroke=\"#009E73\" stroke-width=\"2\" stroke-linejoin=\"round\" stroke-dasharray=\"8 4\""
    ));
    assert!(t.contains(">RbRL (3 seeds)</text>") && t.contains(">PPO (1 seed)</text>"));
    assert!(t.contains(">environment steps</text>") && t.contains(">evaluation return</text>"));
    assert!(t.trim_end().ends_with("</svg>"));
    // y from 0 to 100 (ticks of 20): mean 50 + SE 5 at 55 → y = 40 + 342·(1 − 0.55).
    assert!(
        t.contains(&format!("{:.1},{:.1}", 76.0 + 470.0, 40.0 + 342.0 * 0.45)),
        "{t}"
    );
}

#[test]
fn empty_panels_and_the_overview() {
    let empty = Panel {
        title: "a & b".into(),
        lines: vec![],
    };
    let full = Panel {
        title: "t, n = 3".into(),
        lines: vec![Line {
            algorithm: Algorithm::RbrlKl,
            floor: false,
            seeds: 2,
            points: vec![point(0, 1.0, Some(0.5)), point(10, 2.0, Some(0.5))],
        }],
    };
    let svg = overview(
        "Learning curves",
        &[
            vec![Some(full.clone()), Some(empty.clone())],
            vec![Some(empty), Some(full)],
            vec![None],
        ],
    );
    assert_eq!(
        (svg.width, svg.height),
        (30 + 2 * 340 + 10, 70 + 3 * 250 + 34)
    );
    assert_eq!(svg.text.matches(">no finished runs</text>").count(), 2);
    assert!(svg.text.contains(">a &amp; b</text>"));
    assert_eq!(
        svg.text
            .matches("<polyline class=\"mean\" data-algorithm=\"rbrl-kl\"")
            .count(),
        2
    );
    assert_eq!(svg.text.matches("<g class=\"legend\"").count(), 1);
}

#[test]
fn a_floor_line_is_dashed_in_its_algorithms_colour() {
    let line = |floor, seeds| Line {
        algorithm: Algorithm::Rbrl,
        floor,
        seeds,
        points: vec![point(0, 1.0, Some(0.5)), point(10, 2.0, Some(0.5))],
    };
    let panel = Panel {
        title: "t, n = 3".into(),
        lines: vec![line(false, 3), line(true, 2)],
    };
    let t = figure(&panel).text;
    assert_eq!(
        t.matches("<polyline class=\"mean\" data-algorithm=\"rbrl\"")
            .count(),
        1
    );
    assert_eq!(
        t.matches("<polyline class=\"mean floor\" data-algorithm=\"rbrl\"")
            .count(),
        1
    );
    assert_eq!(
        t.matches("<polygon class=\"band floor\" data-algorithm=\"rbrl\"")
            .count(),
        1
    );
    assert!(t.contains(
        "stroke=\"#D55E00\" stroke-width=\"2\" stroke-linejoin=\"round\" stroke-dasharray=\"5 3\""
    ));
    assert!(t.contains(">RbRL (3 seeds)</text>") && t.contains(">RbRL floor (2 seeds)</text>"));
    let o = overview("x", &[vec![Some(panel)]]).text;
    assert!(o.contains("<g class=\"legend floor\" data-algorithm=\"rbrl\">"));
    assert!(o.contains(">RbRL floor</text>"));
}
