//! Issue 15: the same Figure 2 panel drawn by the hand SVG of src/report/plot.rs
//! (PNG by `rsvg-convert --zoom 2`) and by plotters 0.3.7 (SVG backend, and the
//! bitmap backend at twice the size with DejaVu Sans through ab_glyph). See README.md.
// plot.rs names `super::curves::CurvePoint` and `super::Algorithm`: here they
// are stand-ins at the crate root, beside the project's own plot.rs.
mod curves {
    #[derive(Clone, Debug, PartialEq)]
    pub struct CurvePoint {
        pub env_steps: u64,
        pub seeds: usize,
        pub mean: f64,
        pub se: Option<f64>,
    }
}
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Algorithm {
    Rbrl,
    RbrlKl,
    Ppo,
    Random,
}
impl Algorithm {
    pub fn label(self) -> &'static str {
        match self {
            Self::Rbrl => "RbRL",
            Self::RbrlKl => "RbRL-KL",
            Self::Ppo => "PPO",
            Self::Random => "random",
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Rbrl => "rbrl",
            Self::RbrlKl => "rbrl-kl",
            Self::Ppo => "ppo",
            Self::Random => "random",
        }
    }
}
#[path = "../../../src/report/plot.rs"]
#[allow(dead_code)]
mod plot;
use curves::CurvePoint;
use plot::{Line, Panel};
use plotters::element::DashedPathElement;
use plotters::prelude::*;

fn sample() -> Panel {
    let steps: Vec<u64> = (0..=20).map(|i| i * 25_000).collect();
    let curve = |a: Algorithm, seeds, f: &dyn Fn(f64) -> f64, se: f64| Line {
        algorithm: a,
        seeds,
        points: steps
            .iter()
            .map(|&s| {
                let t = s as f64 / 500_000.0;
                let wiggle = ((s / 25_000) as f64 * 1.7 + seeds as f64).sin() * 12.0;
                CurvePoint {
                    env_steps: s,
                    seeds,
                    mean: f(t) + wiggle,
                    se: (seeds > 1).then_some(se * (0.5 + t)),
                }
            })
            .collect(),
    };
    Panel {
        title: "walker-walk, n = 4".into(),
        lines: vec![
            curve(
                Algorithm::Rbrl,
                5,
                &|t| 40.0 + 520.0 * (1.0 - (-3.0 * t).exp()),
                40.0,
            ),
            curve(
                Algorithm::RbrlKl,
                5,
                &|t| 40.0 + 640.0 * (1.0 - (-3.5 * t).exp()),
                35.0,
            ),
            curve(
                Algorithm::Ppo,
                3,
                &|t| 40.0 + 820.0 * (1.0 - (-4.0 * t).exp()),
                25.0,
            ),
            curve(Algorithm::Random, 1, &|_| 45.0, 5.0),
        ],
    }
}

fn rgb(hex: &str) -> RGBColor {
    let v = u32::from_str_radix(&hex[1..], 16).unwrap();
    RGBColor((v >> 16) as u8, (v >> 8) as u8, v as u8)
}

fn nice(lo: f64, hi: f64) -> (f64, f64, f64) {
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw * (1.0 - 1e-9))
        .unwrap();
    (
        (lo / step + 1e-9).floor() * step,
        (hi / step - 1e-9).ceil() * step,
        step,
    )
}

fn label(v: f64, top: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    if top >= 1e6 {
        format!("{}M", v / 1e6)
    } else if top >= 1e4 {
        format!("{}k", v / 1e3)
    } else {
        format!("{v}")
    }
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    p: &Panel,
    s: u32,
) -> Result<(), Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    let f = s as f64;
    root.fill(&WHITE)?;
    let (plot_area, legend) = root.split_horizontally(560 * s);
    let (mut xl, mut xh, mut yl, mut yh) = (0.0f64, 0.0f64, 0.0f64, f64::MIN);
    for l in &p.lines {
        for q in &l.points {
            let se = q.se.unwrap_or(0.0);
            xl = xl.min(q.env_steps as f64);
            xh = xh.max(q.env_steps as f64);
            yl = yl.min(q.mean - se);
            yh = yh.max(q.mean + se);
        }
    }
    let (x0, x1, xs) = nice(xl, xh);
    let (y0, y1, ys) = nice(yl, yh);
    let xt: Vec<f64> = (0..=((x1 - x0) / xs).round() as i64)
        .map(|i| x0 + i as f64 * xs)
        .collect();
    let yt: Vec<f64> = (0..=((y1 - y0) / ys).round() as i64)
        .map(|i| y0 + i as f64 * ys)
        .collect();
    // plotters scales glyphs to ascent − descent (1.164 em for DejaVu Sans), not to the em
    // as SVG font-size does: enlarge so the text is as large as the hand SVG's.
    let font = |size: f64| {
        ("DejaVu Sans", size * f * 1.164)
            .into_font()
            .color(&RGBColor(0x22, 0x22, 0x22))
    };
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(&p.title, font(17.0))
        .margin_top(10 * s)
        .margin_right(14 * s)
        .x_label_area_size(58 * s)
        .y_label_area_size(76 * s)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(xt.len())
        .y_labels(yt.len())
        .light_line_style(TRANSPARENT)
        .bold_line_style(RGBColor(0xe4, 0xe4, 0xe4).stroke_width(s))
        .axis_style(RGBColor(0x33, 0x33, 0x33).stroke_width(s))
        .x_label_formatter(&|v| label(*v, x1.abs().max(x0.abs())))
        .y_label_formatter(&|v| label(*v, y1.abs().max(y0.abs())))
        .label_style(font(12.0))
        .axis_desc_style(font(14.0))
        .x_desc("environment steps")
        .y_desc("evaluation return")
        .set_tick_mark_size(LabelAreaPosition::Left, (5 * s) as i32)
        .set_tick_mark_size(LabelAreaPosition::Bottom, (5 * s) as i32)
        .draw()?;
    for l in &p.lines {
        if !l.points.iter().any(|q| q.se.is_some()) {
            continue;
        }
        let (c, _) = plot::style(l.algorithm);
        let upper = l
            .points
            .iter()
            .map(|q| (q.env_steps as f64, q.mean + q.se.unwrap_or(0.0)));
        let lower = l
            .points
            .iter()
            .rev()
            .map(|q| (q.env_steps as f64, q.mean - q.se.unwrap_or(0.0)));
        chart.draw_series(std::iter::once(Polygon::new(
            upper.chain(lower).collect::<Vec<_>>(),
            rgb(c).mix(0.2).filled(),
        )))?;
    }
    for l in &p.lines {
        let (c, dash) = plot::style(l.algorithm);
        let st = rgb(c).stroke_width(2 * s);
        let pts: Vec<(f64, f64)> = l
            .points
            .iter()
            .map(|q| (q.env_steps as f64, q.mean))
            .collect();
        match dash {
            None => {
                chart.draw_series(LineSeries::new(pts, st))?;
            }
            Some(d) => {
                let (a, b) = d.split_once(' ').unwrap();
                let (a, b): (u32, u32) = (a.parse().unwrap(), b.parse().unwrap());
                chart.draw_series(DashedLineSeries::new(pts, a * s, b * s, st))?;
            }
        }
    }
    for (i, l) in p.lines.iter().enumerate() {
        let (c, dash) = plot::style(l.algorithm);
        let (x, y) = (18 * s as i32, (40 + 14 + 24 * i as i32) * s as i32);
        legend.draw(&Rectangle::new(
            [(x, y - 5 * s as i32), (x + 28 * s as i32, y + 5 * s as i32)],
            rgb(c).mix(0.2).filled(),
        ))?;
        let st = rgb(c).stroke_width((2.5 * f) as u32);
        match dash {
            None => legend.draw(&PathElement::new(vec![(x, y), (x + 28 * s as i32, y)], st))?,
            Some(d) => {
                let (a, b) = d.split_once(' ').unwrap();
                let (a, b): (i32, i32) = (a.parse().unwrap(), b.parse().unwrap());
                legend.draw(&DashedPathElement::new(
                    vec![(x, y), (x + 28 * s as i32, y)],
                    a * s as i32,
                    b * s as i32,
                    st,
                ))?
            }
        }
        let seeds = if l.seeds == 1 { "seed" } else { "seeds" };
        legend.draw(&Text::new(
            format!("{} ({} {seeds})", l.algorithm.label(), l.seeds),
            (x + 34 * s as i32, y),
            font(13.0).pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Left,
                plotters::style::text_anchor::VPos::Center,
            )),
        ))?;
    }
    root.present()?;
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let bytes: &'static [u8] = Box::leak(
        std::fs::read("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf")?.into_boxed_slice(),
    );
    plotters::style::register_font("DejaVu Sans", FontStyle::Normal, bytes).map_err(|_| "font")?;
    let p = sample();
    let out = std::path::Path::new("out");
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join("hand.svg"), plot::figure(&p).text)?;
    let st = std::process::Command::new("rsvg-convert")
        .args(["--zoom", "2", "--output", "out/hand.png", "out/hand.svg"])
        .status()?;
    assert!(st.success());
    draw(
        SVGBackend::new("out/plotters.svg", (760, 440)).into_drawing_area(),
        &p,
        1,
    )?;
    draw(
        BitMapBackend::new("out/plotters.png", (1520, 880)).into_drawing_area(),
        &p,
        2,
    )?;
    Ok(())
}
