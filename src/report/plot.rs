//! Figure 2 as SVG, written by hand: learning curves, mean evaluation return
//! over seeds with a ±1 standard-error band, one line per algorithm.
//!
//! For: one figure per task × n ([`figure`]) and an overview grid of them
//! ([`overview`]), as SVG text that resvg (the command's PNGs) and browsers
//! render the same. Pure; the command writes the files and makes the PNGs.
//! Not for: averaging ([`super::curves`]).
//!
//! Each algorithm has one colour from the Okabe–Ito palette, which readers
//! with any common colour-vision deficiency tell apart (RbRL vermillion,
//! RbRL-KL blue, PPO bluish green, random black), and the baselines are
//! dashed as well, so the figure also reads in grey. The floor of RbRL or
//! RbRL-KL (its runs rated by uniformly random classes) is drawn in its
//! algorithm's colour, dashed ([`FLOOR_DASH`]), as `class="mean floor"` and
//! `class="band floor"`, and its legend says "floor". Lines are
//! `<polyline class="mean">`, bands `<polygon class="band">`, both with
//! `data-algorithm="rbrl"` etc.; a line of one point is a dot. Axes start at
//! 0 unless the data go below it, and carry ticks at 1, 2 or 5 × 10^k;
//! steps are labelled with k and M. Text is in "DejaVu Sans, sans-serif"
//! on a white background.
//!
//! Why by hand and not plotters (issue 15; docs/plots-eval/ has both PNGs and
//! the program that made them): plotters 0.3.7's SVG is as good, but its PNGs,
//! which would have replaced `rsvg-convert` (then the PNGs' renderer; resvg is
//! now), read worse. With the one text path that
//! needs no system library (ab_glyph), glyphs are placed without their side
//! bearings, so letter spacing is uneven ("en vironment"), and text comes out
//! 14 % smaller than the same size in SVG; plotters-bitmap draws lines, dashes
//! and bands without antialiasing (stair-stepped curves, dotted baselines
//! breaking into blobs). The legend beside the plot, the one-point dot and
//! the 1/2/5 ticks would still be ours to draw or steer.

use super::curves::CurvePoint;
use super::Algorithm;
use std::fmt::Write;

/// One algorithm's curve in a panel.
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    pub algorithm: Algorithm,
    /// The algorithm's floor (its runs rated by uniformly random classes).
    pub floor: bool,
    /// Finished seeds behind it (the legend says how many).
    pub seeds: usize,
    pub points: Vec<CurvePoint>,
}

/// One plot: a title and its lines (none: "no finished runs").
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    pub title: String,
    pub lines: Vec<Line>,
}

/// An SVG document and its size in pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct Svg {
    pub text: String,
    pub width: u32,
    pub height: u32,
}

/// An algorithm's colour and, for the baselines, its dash pattern.
pub fn style(a: Algorithm) -> (&'static str, Option<&'static str>) {
    match a {
        Algorithm::Rbrl => ("#D55E00", None),
        Algorithm::RbrlKl => ("#0072B2", None),
        Algorithm::Ppo => ("#009E73", Some("8 4")),
        Algorithm::Random => ("#000000", Some("2 3")),
    }
}

/// The dash pattern of a floor line.
pub const FLOOR_DASH: &str = "5 3";

/// A line's colour, dash pattern and class suffix (` floor` for a floor).
fn line_style(a: Algorithm, floor: bool) -> (&'static str, Option<&'static str>, &'static str) {
    let (colour, dash) = style(a);
    if floor {
        (colour, Some(FLOOR_DASH), " floor")
    } else {
        (colour, dash, "")
    }
}

const FONT: &str = "DejaVu Sans, sans-serif";
const X_LABEL: &str = "environment steps";
const Y_LABEL: &str = "evaluation return";

#[derive(Clone, Copy)]
struct Rect {
    x: f64,
    y: f64,
    w: f64,
    h: f64,
}

#[derive(Clone, Copy)]
struct Fonts {
    title: f64,
    tick: f64,
}

/// One figure: the panel with axis labels and a legend on its right.
pub fn figure(panel: &Panel) -> Svg {
    let (width, height) = (760, 440);
    let mut out = header(width, height);
    let plot = Rect {
        x: 76.0,
        y: 40.0,
        w: 470.0,
        h: 342.0,
    };
    draw_panel(
        &mut out,
        plot,
        panel,
        Fonts {
            title: 17.0,
            tick: 12.0,
        },
    );
    text(
        &mut out,
        plot.x + plot.w / 2.0,
        plot.y + plot.h + 44.0,
        14.0,
        "middle",
        X_LABEL,
    );
    y_label(&mut out, 20.0, plot.y + plot.h / 2.0, 14.0);
    for (i, l) in panel.lines.iter().enumerate() {
        let (x, y) = (plot.x + plot.w + 18.0, plot.y + 14.0 + 24.0 * i as f64);
        legend_entry(
            &mut out,
            x,
            y,
            (l.algorithm, l.floor),
            &legend_text(l),
            13.0,
        );
    }
    out += "</svg>\n";
    Svg {
        text: out,
        width,
        height,
    }
}

/// The overview: `rows` of panels (`None`: an empty place; columns as many
/// as the longest row), a title, one legend for every algorithm that
/// appears, shared axis labels.
pub fn overview(title: &str, rows: &[Vec<Option<Panel>>]) -> Svg {
    let cols = rows.iter().map(Vec::len).max().unwrap_or(1).max(1);
    let (cell_w, cell_h) = (340.0, 250.0);
    let (left, top, bottom) = (30.0, 70.0, 34.0);
    let width = (left + cols as f64 * cell_w + 10.0) as u32;
    let height = (top + rows.len() as f64 * cell_h + bottom) as u32;
    let mut out = header(width, height);
    text(&mut out, width as f64 / 2.0, 24.0, 17.0, "middle", title);
    let mut present: Vec<(Algorithm, bool)> = rows
        .iter()
        .flatten()
        .flatten()
        .flat_map(|p| p.lines.iter().map(|l| (l.algorithm, l.floor)))
        .collect();
    present.sort();
    present.dedup();
    let legend_w = 120.0;
    let x0 = width as f64 / 2.0 - legend_w * present.len() as f64 / 2.0;
    for (i, &(a, floor)) in present.iter().enumerate() {
        let label = if floor {
            format!("{} floor", a.label())
        } else {
            a.label().to_string()
        };
        legend_entry(
            &mut out,
            x0 + legend_w * i as f64,
            50.0,
            (a, floor),
            &label,
            13.0,
        );
    }
    for (r, row) in rows.iter().enumerate() {
        for (c, panel) in row.iter().enumerate() {
            let Some(panel) = panel else { continue };
            let plot = Rect {
                x: left + c as f64 * cell_w + 56.0,
                y: top + r as f64 * cell_h + 26.0,
                w: cell_w - 70.0,
                h: cell_h - 26.0 - 36.0,
            };
            draw_panel(
                &mut out,
                plot,
                panel,
                Fonts {
                    title: 13.0,
                    tick: 10.0,
                },
            );
        }
    }
    text(
        &mut out,
        left + cols as f64 * cell_w / 2.0,
        height as f64 - 10.0,
        14.0,
        "middle",
        X_LABEL,
    );
    y_label(&mut out, 18.0, top + rows.len() as f64 * cell_h / 2.0, 14.0);
    out += "</svg>\n";
    Svg {
        text: out,
        width,
        height,
    }
}

fn legend_text(l: &Line) -> String {
    let s = if l.seeds == 1 { "" } else { "s" };
    let floor = if l.floor { " floor" } else { "" };
    format!("{}{floor} ({} seed{s})", l.algorithm.label(), l.seeds)
}

fn header(width: u32, height: u32) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" \
         viewBox=\"0 0 {width} {height}\" font-family=\"{FONT}\">\n\
         <rect x=\"0\" y=\"0\" width=\"{width}\" height=\"{height}\" fill=\"#ffffff\"/>\n"
    )
}

/// Escapes text for SVG content and attributes.
fn xml(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn text(out: &mut String, x: f64, y: f64, size: f64, anchor: &str, s: &str) {
    let _ = writeln!(
        out,
        "<text x=\"{x:.1}\" y=\"{y:.1}\" font-size=\"{size}\" text-anchor=\"{anchor}\" \
         fill=\"#222222\">{}</text>",
        xml(s)
    );
}

fn y_label(out: &mut String, x: f64, y: f64, size: f64) {
    let _ = writeln!(
        out,
        "<text x=\"{x:.1}\" y=\"{y:.1}\" font-size=\"{size}\" text-anchor=\"middle\" \
         fill=\"#222222\" transform=\"rotate(-90 {x:.1} {y:.1})\">{Y_LABEL}</text>"
    );
}

fn dash_attr(dash: Option<&str>) -> String {
    dash.map(|d| format!(" stroke-dasharray=\"{d}\""))
        .unwrap_or_default()
}

/// A legend entry: a short band swatch with the line across it, then the label.
fn legend_entry(
    out: &mut String,
    x: f64,
    y: f64,
    (a, floor): (Algorithm, bool),
    label: &str,
    size: f64,
) {
    let (colour, dash, class) = line_style(a, floor);
    let _ = writeln!(
        out,
        "<g class=\"legend{class}\" data-algorithm=\"{}\">\
         <rect x=\"{x:.1}\" y=\"{:.1}\" width=\"28\" height=\"10\" fill=\"{colour}\" fill-opacity=\"0.2\"/>\
         <line x1=\"{x:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"{colour}\" stroke-width=\"2.5\"{}/>\
         </g>",
        a.name(),
        y - 5.0,
        x + 28.0,
        dash_attr(dash)
    );
    text(out, x + 34.0, y + size * 0.35, size, "start", label);
}

/// An axis: its range (tick-aligned) and ticks.
#[derive(Clone, Debug, PartialEq)]
struct Axis {
    lo: f64,
    hi: f64,
    step: f64,
    ticks: Vec<f64>,
}

/// About `target` intervals at 1, 2 or 5 × 10^k covering `[lo, hi]`; an
/// empty range is widened first.
fn nice_axis(mut lo: f64, mut hi: f64, target: f64) -> Axis {
    if hi <= lo {
        let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo, hi) = (lo - pad, hi + pad);
    }
    let raw = (hi - lo) / target;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * mag);
    let first = (lo / step + 1e-9).floor();
    let last = (hi / step - 1e-9).ceil();
    let ticks: Vec<f64> = (0..=(last - first) as i64)
        .map(|i| (first + i as f64) * step)
        .collect();
    Axis {
        lo: first * step,
        hi: last * step,
        step,
        ticks,
    }
}

/// A tick's label: `0`, `250`, `1.5k` (from 10⁴ up), `2M` (from 10⁶ up),
/// with the decimals the step needs.
fn tick_label(v: f64, axis: &Axis) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let top = axis.lo.abs().max(axis.hi.abs());
    let (div, suffix) = if top >= 1e6 {
        (1e6, "M")
    } else if top >= 1e4 {
        (1e3, "k")
    } else {
        (1.0, "")
    };
    let decimals = (-(axis.step / div).log10().floor()).clamp(0.0, 6.0) as usize;
    format!("{:.*}{suffix}", decimals, v / div)
}

/// Axes, grid, bands, lines and title of one panel inside `plot`.
fn draw_panel(out: &mut String, plot: Rect, panel: &Panel, fonts: Fonts) {
    text(
        out,
        plot.x + plot.w / 2.0,
        plot.y - 10.0,
        fonts.title,
        "middle",
        &panel.title,
    );
    let points = || panel.lines.iter().flat_map(|l| l.points.iter());
    if points().next().is_none() {
        let _ = writeln!(
            out,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#bbbbbb\"/>",
            plot.x, plot.y, plot.w, plot.h
        );
        text(
            out,
            plot.x + plot.w / 2.0,
            plot.y + plot.h / 2.0,
            fonts.tick + 2.0,
            "middle",
            "no finished runs",
        );
        return;
    }
    let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (0.0f64, 0.0f64, 0.0f64, f64::MIN);
    for p in points() {
        let se = p.se.unwrap_or(0.0);
        x_lo = x_lo.min(p.env_steps as f64);
        x_hi = x_hi.max(p.env_steps as f64);
        y_lo = y_lo.min(p.mean - se);
        y_hi = y_hi.max(p.mean + se);
    }
    let (xa, ya) = (nice_axis(x_lo, x_hi, 5.0), nice_axis(y_lo, y_hi, 5.0));
    let sx = |v: f64| plot.x + (v - xa.lo) / (xa.hi - xa.lo) * plot.w;
    let sy = |v: f64| plot.y + plot.h - (v - ya.lo) / (ya.hi - ya.lo) * plot.h;
    // Grid and ticks.
    for &v in &ya.ticks {
        let y = sy(v);
        let _ = writeln!(
            out,
            "<line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#e4e4e4\" stroke-width=\"1\"/>",
            plot.x,
            plot.x + plot.w
        );
        let _ = writeln!(
            out,
            "<line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#333333\"/>",
            plot.x - 5.0,
            plot.x
        );
        let label = tick_label(v, &ya);
        text(
            out,
            plot.x - 8.0,
            y + fonts.tick * 0.35,
            fonts.tick,
            "end",
            &label,
        );
    }
    for &v in &xa.ticks {
        let x = sx(v);
        let bottom = plot.y + plot.h;
        let _ = writeln!(
            out,
            "<line x1=\"{x:.1}\" y1=\"{bottom:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#333333\"/>",
            bottom + 5.0
        );
        let label = tick_label(v, &xa);
        text(
            out,
            x,
            bottom + 8.0 + fonts.tick,
            fonts.tick,
            "middle",
            &label,
        );
    }
    // Bands below every line, then the lines.
    for l in panel
        .lines
        .iter()
        .filter(|l| l.points.iter().any(|p| p.se.is_some()))
    {
        let (colour, _, class) = line_style(l.algorithm, l.floor);
        let upper = l
            .points
            .iter()
            .map(|p| (p.env_steps, p.mean + p.se.unwrap_or(0.0)));
        let lower = l
            .points
            .iter()
            .rev()
            .map(|p| (p.env_steps, p.mean - p.se.unwrap_or(0.0)));
        let pts = coords(upper.chain(lower), &sx, &sy);
        let _ = writeln!(
            out,
            "<polygon class=\"band{class}\" data-algorithm=\"{}\" points=\"{pts}\" fill=\"{colour}\" \
             fill-opacity=\"0.2\" stroke=\"none\"/>",
            l.algorithm.name()
        );
    }
    for l in &panel.lines {
        let (colour, dash, class) = line_style(l.algorithm, l.floor);
        if let [p] = l.points.as_slice() {
            let _ = writeln!(
                out,
                "<circle class=\"mean{class}\" data-algorithm=\"{}\" cx=\"{:.1}\" cy=\"{:.1}\" r=\"3.5\" fill=\"{colour}\"/>",
                l.algorithm.name(),
                sx(p.env_steps as f64),
                sy(p.mean)
            );
            continue;
        }
        let pts = coords(l.points.iter().map(|p| (p.env_steps, p.mean)), &sx, &sy);
        let _ = writeln!(
            out,
            "<polyline class=\"mean{class}\" data-algorithm=\"{}\" points=\"{pts}\" fill=\"none\" \
             stroke=\"{colour}\" stroke-width=\"2\" stroke-linejoin=\"round\"{}/>",
            l.algorithm.name(),
            dash_attr(dash)
        );
    }
    // The axes last, over the bands.
    let _ = writeln!(
        out,
        "<path d=\"M{:.1},{:.1} V{:.1} H{:.1}\" fill=\"none\" stroke=\"#333333\" stroke-width=\"1.2\"/>",
        plot.x,
        plot.y,
        plot.y + plot.h,
        plot.x + plot.w
    );
}

fn coords(
    pts: impl Iterator<Item = (u64, f64)>,
    sx: &dyn Fn(f64) -> f64,
    sy: &dyn Fn(f64) -> f64,
) -> String {
    let v: Vec<String> = pts
        .map(|(x, y)| format!("{:.1},{:.1}", sx(x as f64), sy(y)))
        .collect();
    v.join(" ")
}

#[cfg(test)]
#[path = "plot_tests.rs"]
mod tests;
