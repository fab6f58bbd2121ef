//! Line charts as SVG, rasterised to PNG with resvg. Plot functions take plain data.

use anyhow::Context;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::OnceLock;

const COLORS: [&str; 6] = [
    "#1f77b4", "#2ca02c", "#d62728", "#9467bd", "#ff7f0e", "#17becf",
];
const WIDTH: f64 = 960.0;
const PANEL_H: f64 = 240.0;
const LEFT: f64 = 90.0;
const RIGHT: f64 = 20.0;
const TOP: f64 = 70.0;
const GAP: f64 = 50.0;

/// One line.
pub struct Series {
    /// Legend text.
    pub name: String,
    /// Points (x, y); non-finite points break the line.
    pub points: Vec<(f64, f64)>,
}

/// A vertical line across a panel at `x`, labelled (a push, a fall, a characteristic time).
#[derive(Clone)]
pub struct Mark {
    /// Where, in the chart's x units.
    pub x: f64,
    /// Text beside the line.
    pub label: String,
}

/// One panel: axes shared by its series.
#[derive(Default)]
pub struct Panel {
    /// Y axis label.
    pub y_label: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Log-scale y (non-positive values are dropped).
    pub log_y: bool,
    /// Vertical marks.
    pub marks: Vec<Mark>,
    /// A sentence written in the panel (what a reader should know about it, e.g. that it is flat).
    pub note: Option<String>,
}

impl Panel {
    /// A panel of one line, `name`, labelled `y_label`.
    pub fn one(y_label: &str, name: &str, points: Vec<(f64, f64)>) -> Panel {
        Panel {
            y_label: y_label.into(),
            series: vec![Series {
                name: name.into(),
                points,
            }],
            ..Default::default()
        }
    }
}

/// Panels stacked over a shared x axis.
pub struct Chart {
    /// Title at the top.
    pub title: String,
    /// X axis label (under the last panel).
    pub x_label: String,
    /// Log-scale x (non-positive values are dropped).
    pub log_x: bool,
    /// The panels.
    pub panels: Vec<Panel>,
}

impl Chart {
    /// Writes `<stem>.svg` and `<stem>.png`; returns their paths.
    pub fn write(&self, dir: &Path, stem: &str) -> anyhow::Result<[std::path::PathBuf; 2]> {
        let svg = self.to_svg();
        let svg_path = dir.join(format!("{stem}.svg"));
        let png_path = dir.join(format!("{stem}.png"));
        crate_io::write_atomic(&svg_path, svg.as_bytes())
            .with_context(|| format!("writing {}", svg_path.display()))?;
        // A signal while rasterising (the slow step) ends the command with 128 + its number.
        if let Some(code) = super::experiments::signal_received() {
            return Err(super::Exit {
                code,
                message: format!(
                    "stopped by {} while plotting; {} is written, the PNG is not",
                    super::experiments::stopped_by(),
                    svg_path.display()
                ),
            }
            .into());
        }
        let png = rasterise(&svg).context("rendering the plot to PNG")?;
        crate_io::write_atomic(&png_path, &png)
            .with_context(|| format!("writing {}", png_path.display()))?;
        Ok([svg_path, png_path])
    }

    /// The chart as an SVG document.
    pub fn to_svg(&self) -> String {
        let height = TOP + self.panels.len() as f64 * (PANEL_H + GAP) + 10.0;
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" font-family="{FONT_FAMILY}" font-size="12">"#
        );
        let _ = write!(
            s,
            r#"<rect width="100%" height="100%" fill="white"/><text x="{}" y="28" font-size="16" text-anchor="middle">{}</text>"#,
            WIDTH / 2.0,
            esc(&self.title)
        );
        let map_x = |x: f64| if self.log_x { x.log10() } else { x };
        let (x_min, x_max) = range(
            self.panels
                .iter()
                .flat_map(|p| p.series.iter())
                .flat_map(|s| s.points.iter().map(|p| p.0))
                .chain(self.panels.iter().flat_map(|p| p.marks.iter().map(|m| m.x)))
                .filter(|x| !self.log_x || *x > 0.0)
                .map(map_x),
        );
        for (i, panel) in self.panels.iter().enumerate() {
            let top = TOP + i as f64 * (PANEL_H + GAP);
            let last = i + 1 == self.panels.len();
            draw_panel(
                &mut s,
                panel,
                top,
                (x_min, x_max),
                last.then_some(&self.x_label),
                self.log_x,
            );
        }
        s.push_str("</svg>\n");
        s
    }
}

fn draw_panel(
    s: &mut String,
    panel: &Panel,
    top: f64,
    (x0, x1): (f64, f64),
    x_label: Option<&String>,
    log_x: bool,
) {
    let map_x = |x: f64| if log_x { x.log10() } else { x };
    let w = WIDTH - LEFT - RIGHT;
    // A log axis needs positive values; with none (a cost that is 0 throughout) fall back to linear.
    let log_y = panel.log_y
        && panel
            .series
            .iter()
            .any(|s| s.points.iter().any(|p| p.1.is_finite() && p.1 > 0.0));
    let map_y = |y: f64| if log_y { y.log10() } else { y };
    let usable = |y: f64| y.is_finite() && (!log_y || y > 0.0);
    let (mut y0, mut y1) = range(
        panel
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .filter(|y| usable(*y))
            .map(map_y),
    );
    if y0 == y1 {
        y0 -= 1.0;
        y1 += 1.0;
    }
    let span_x = if x1 > x0 { x1 - x0 } else { 1.0 };
    let px = |x: f64| LEFT + (x - x0) / span_x * w;
    let py = |y: f64| top + PANEL_H - (y - y0) / (y1 - y0) * PANEL_H;
    let _ = write!(
        s,
        r##"<rect x="{LEFT}" y="{top}" width="{w}" height="{PANEL_H}" fill="none" stroke="#444"/>"##
    );
    let y_ticks = if log_y {
        log_ticks(y0, y1)
    } else {
        ticks(y0, y1)
    };
    let y_labels = tick_labels(&y_ticks, log_y);
    for (t, label) in y_ticks.into_iter().zip(y_labels) {
        let y = py(t);
        let _ = write!(
            s,
            r##"<line x1="{LEFT}" x2="{}" y1="{y:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{}" y="{:.1}" text-anchor="end">{label}</text>"##,
            LEFT + w,
            LEFT - 6.0,
            y + 4.0
        );
    }
    let x_ticks = if log_x {
        log_ticks(x0, x1)
    } else {
        ticks(x0, x1)
    };
    let x_labels = tick_labels(&x_ticks, log_x);
    for (t, label) in x_ticks.into_iter().zip(x_labels) {
        let x = px(t);
        let _ = write!(
            s,
            r##"<line x1="{x:.1}" x2="{x:.1}" y1="{top}" y2="{}" stroke="#eee"/><text x="{x:.1}" y="{}" text-anchor="middle">{label}</text>"##,
            top + PANEL_H,
            top + PANEL_H + 16.0,
        );
    }
    let _ = write!(
        s,
        r#"<text transform="translate(18,{:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
        top + PANEL_H / 2.0,
        esc(&panel.y_label)
    );
    if let Some(label) = x_label {
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            LEFT + w / 2.0,
            top + PANEL_H + 34.0,
            esc(label)
        );
    }
    // The legend runs along the top edge, above the panel, so that it never hides the data.
    let mut legend_x = LEFT;
    for (k, series) in panel.series.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        let mut d = String::new();
        let mut pen_down = false;
        for &(x, y) in &series.points {
            if !x.is_finite() || (log_x && x <= 0.0) || !usable(y) {
                pen_down = false;
                continue;
            }
            let (sx, sy) = (px(map_x(x)), py(map_y(y)));
            let _ = write!(d, "{}{sx:.2},{sy:.2} ", if pen_down { "L" } else { "M" });
            pen_down = true;
        }
        let _ = write!(
            s,
            r#"<path d="{d}" fill="none" stroke="{color}" stroke-width="1.5"/>"#
        );
        let ly = top - 8.0;
        let _ = write!(
            s,
            r#"<line x1="{legend_x}" x2="{}" y1="{ly}" y2="{ly}" stroke="{color}" stroke-width="2"/><text x="{}" y="{}">{}</text>"#,
            legend_x + 20.0,
            legend_x + 26.0,
            ly + 4.0,
            esc(&series.name)
        );
        // About 7 px a character at 12 px DejaVu Sans.
        legend_x += 26.0 + 7.0 * series.name.chars().count() as f64 + 24.0;
    }
    for (k, mark) in panel.marks.iter().enumerate() {
        if !mark.x.is_finite() || (log_x && mark.x <= 0.0) {
            continue;
        }
        let x = px(map_x(mark.x));
        if !(LEFT - 0.5..=LEFT + w + 0.5).contains(&x) {
            continue;
        }
        // The label reads leftwards from the line when the line is in the right half; each mark's
        // label has its own row, so that marks close together stay readable.
        let (anchor, tx) = if x > LEFT + w / 2.0 {
            ("end", x - 4.0)
        } else {
            ("start", x + 4.0)
        };
        let _ = write!(
            s,
            r##"<line x1="{x:.1}" x2="{x:.1}" y1="{top}" y2="{}" stroke="#555" stroke-dasharray="5,4"/><text x="{tx:.1}" y="{}" text-anchor="{anchor}" fill="#333">{}</text>"##,
            top + PANEL_H,
            top + 16.0 + 16.0 * k as f64,
            esc(&mark.label)
        );
    }
    if let Some(note) = &panel.note {
        let _ = write!(
            s,
            r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="14" fill="#900">{}</text>"##,
            LEFT + w / 2.0,
            top + PANEL_H / 2.0 - 10.0,
            esc(note)
        );
    }
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo.is_finite() {
        (lo, hi)
    } else {
        (0.0, 1.0)
    }
}

/// About six round tick values covering [lo, hi].
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = hi - lo;
    if !span.is_finite() || span <= 0.0 {
        return vec![lo];
    }
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let start = (lo / step).ceil() as i64;
    let end = (hi / step).floor() as i64;
    (start..=end).map(|i| i as f64 * step).collect()
}

/// Ticks for a log axis spanning decades `lo..hi` (log10 values): whole decades when there are
/// at least two, else 1-2-5 steps, else every whole multiple, else (a range within one step of
/// those, e.g. 36000 to 40000) the linear axis's round steps of the values; returned as log10
/// values, so that each label is a round number.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let within = |mantissas: &[f64]| -> Vec<f64> {
        (lo.floor() as i64..=hi.ceil() as i64)
            .flat_map(|d| {
                mantissas
                    .iter()
                    .map(move |m| (m * 10f64.powi(d as i32)).log10())
            })
            .filter(|t| (lo - 1e-9..=hi + 1e-9).contains(t))
            .collect()
    };
    if !(lo.is_finite() && hi.is_finite()) || hi - lo > 60.0 {
        return ticks(lo, hi);
    }
    for mantissas in [
        &[1.0][..],
        &[1.0, 2.0, 5.0],
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
    ] {
        let t = within(mantissas);
        if t.len() >= 2 {
            // Many decades: keep about six.
            let every = t.len().div_ceil(7);
            return t.into_iter().step_by(every).collect();
        }
    }
    // Never the round steps of the log10 values: their labels (10^4.56 = 36307.8055) are not.
    let values: Vec<f64> = ticks(10f64.powf(lo), 10f64.powf(hi))
        .into_iter()
        .filter(|v| *v > 0.0)
        .map(f64::log10)
        .collect();
    if values.is_empty() {
        vec![lo]
    } else {
        values
    }
}

/// The labels of an axis's ticks (log10 values when `log`): each as [`fmt_tick_with`] writes it,
/// with as many more digits as make every label differ from its neighbours (a narrow axis, 123400 to
/// 123600, is 1.234e5 and 1.236e5, never 1.2e5 twice).
fn tick_labels(ticks: &[f64], log: bool) -> Vec<String> {
    let values: Vec<f64> = if log {
        ticks.iter().map(|t| 10f64.powf(*t)).collect()
    } else {
        ticks.to_vec()
    };
    let labels =
        |extra: usize| -> Vec<String> { values.iter().map(|v| fmt_tick_with(*v, extra)).collect() };
    (0..=12)
        .map(labels)
        .find(|l| l.windows(2).all(|w| w[0] != w[1]))
        .unwrap_or_else(|| labels(12))
}

/// `v` with `extra` more digits than a tick's usual: one after the point in scientific notation
/// (outside 1e-3..1e5), else up to four decimals, trailing zeros dropped.
fn fmt_tick_with(v: f64, extra: usize) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.*e}", 1 + extra)
    } else {
        let s = format!("{v:.*}", 4 + extra);
        let s = s.trim_end_matches('0').trim_end_matches('.');
        if s == "-0" {
            "0".into()
        } else {
            s.to_string()
        }
    }
}

fn esc(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The family of the embedded font, the only one the renderer knows.
pub const FONT_FAMILY: &str = "DejaVu Sans";

/// DejaVu Sans (Bitstream Vera licence, `data/fonts/LICENSE-DejaVu`), embedded so that every plot
/// has its text on a machine without fonts.
static FONT: &[u8] = include_bytes!("../../data/fonts/DejaVuSans.ttf");

fn render(svg: &str) -> anyhow::Result<resvg::tiny_skia::Pixmap> {
    use resvg::{tiny_skia, usvg};
    static FONTS: OnceLock<std::sync::Arc<usvg::fontdb::Database>> = OnceLock::new();
    let fonts = FONTS.get_or_init(|| {
        let mut db = usvg::fontdb::Database::new();
        db.load_font_data(FONT.to_vec());
        db.set_sans_serif_family(FONT_FAMILY);
        std::sync::Arc::new(db)
    });
    let options = usvg::Options {
        fontdb: fonts.clone(),
        font_family: FONT_FAMILY.to_string(),
        ..usvg::Options::default()
    };
    let tree = usvg::Tree::from_str(svg, &options)?;
    let size = tree.size().to_int_size();
    let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| anyhow::anyhow!("the plot has no area"))?;
    resvg::render(&tree, tiny_skia::Transform::default(), &mut pixmap.as_mut());
    Ok(pixmap)
}

fn rasterise(svg: &str) -> anyhow::Result<Vec<u8>> {
    Ok(render(svg)?.encode_png()?)
}

use nxtbal::io as crate_io;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(ticks(0.0, 10.0), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let t = ticks(-0.013, 0.052);
        assert!(t.first().unwrap() >= &-0.013 && t.last().unwrap() <= &0.052 && t.len() == 3);
    }

    #[test]
    fn log_ticks_are_round_numbers() {
        let labels = |lo: f64, hi: f64| -> Vec<String> {
            tick_labels(&log_ticks(lo.log10(), hi.log10()), true)
        };
        assert_eq!(labels(0.01, 10.0), ["0.01", "0.1", "1", "10"]);
        assert_eq!(labels(0.039, 0.41), ["0.05", "0.1", "0.2"]);
        assert_eq!(
            labels(0.031, 0.095),
            ["0.04", "0.05", "0.06", "0.07", "0.08", "0.09"]
        );
        // A narrow range (a swarm's cost converging from 39811 to 36308): the values' own round
        // steps, 1000 apart, not 10 to the round steps of their logarithms (36307.8055, ...).
        assert_eq!(labels(36307.8, 39810.7), ["37000", "38000", "39000"]);
        assert_eq!(labels(1.021, 1.09), ["1.04", "1.06", "1.08"]);
    }

    #[test]
    fn tick_labels_differ_on_a_narrow_axis() {
        // A robust tune's worst cost converging from 131000 to 121000 on its log axis: 2000
        // apart, which one digit after the point (1.2e5, 1.2e5, 1.3e5, ...) cannot tell apart.
        let log = |lo: f64, hi: f64| tick_labels(&log_ticks(lo.log10(), hi.log10()), true);
        assert_eq!(
            log(121000.0, 131000.0),
            ["1.22e5", "1.24e5", "1.26e5", "1.28e5", "1.30e5"]
        );
        // The same on a linear axis, below 1e-3 and near 1 (four decimals give "1" four times).
        let linear = |lo: f64, hi: f64| tick_labels(&ticks(lo, hi), false);
        assert_eq!(
            linear(121000.0, 131000.0),
            ["1.22e5", "1.24e5", "1.26e5", "1.28e5", "1.30e5"]
        );
        assert_eq!(
            linear(1.00001, 1.00009),
            ["1.00002", "1.00004", "1.00006", "1.00008"]
        );
        assert_eq!(
            linear(0.000121, 0.000131),
            ["1.22e-4", "1.24e-4", "1.26e-4", "1.28e-4", "1.30e-4"]
        );
        // A wide axis keeps its short labels.
        assert_eq!(
            linear(0.0, 200000.0),
            ["0", "50000", "1.0e5", "1.5e5", "2.0e5"]
        );
        // And the convergence plot, as tune draws it, writes each y label once.
        let mut c = chart("convergence");
        c.panels[0].log_y = true;
        c.panels[0].series[0].points = vec![(63.0, 131000.0), (300.0, 121000.0)];
        let svg = c.to_svg();
        let labels: Vec<&str> = svg
            .split(r#"text-anchor="end">"#)
            .skip(1)
            .map(|t| t.split('<').next().unwrap())
            .collect();
        assert_eq!(labels, ["1.22e5", "1.24e5", "1.26e5", "1.28e5", "1.30e5"]);
    }

    fn chart(title: &str) -> Chart {
        Chart {
            title: title.into(),
            x_label: "time (s)".into(),
            log_x: false,
            panels: vec![Panel {
                y_label: "theta (deg)".into(),
                series: vec![Series {
                    name: "theta".into(),
                    points: vec![(0.0, 0.0), (1.0, 1.0)],
                }],
                log_y: false,
                ..Default::default()
            }],
        }
    }

    /// Dark pixels (all channels under 100) in rows `y0..y1`.
    fn dark_pixels(p: &resvg::tiny_skia::Pixmap, y0: u32, y1: u32) -> usize {
        (y0..y1)
            .flat_map(|y| (0..p.width()).map(move |x| (x, y)))
            .filter(|&(x, y)| {
                let c = p.pixel(x, y).unwrap();
                c.red() < 100 && c.green() < 100 && c.blue() < 100
            })
            .count()
    }

    #[test]
    fn the_title_is_drawn_with_the_embedded_font_alone() {
        // The renderer loads no system fonts: a title strip with text has ink, one without has none.
        let with = render(&chart("Response of the seed").to_svg()).unwrap();
        let without = render(&chart("").to_svg()).unwrap();
        assert_eq!(dark_pixels(&without, 10, 34), 0);
        let ink = dark_pixels(&with, 10, 34);
        // 20 glyphs at 16 px: a few hundred dark pixels, all within the centred title's width.
        assert!(ink > 200, "{ink} dark pixels in the title strip");
        // The axis labels and ticks are there too: the panel area has more ink with text than
        // the bare frame, line and grid would give (same chart, text stripped).
        let svg = chart("").to_svg();
        let no_text = strip_text(&svg);
        let bare = render(&no_text).unwrap();
        assert!(
            dark_pixels(&without, 34, without.height())
                > dark_pixels(&bare, 34, bare.height()) + 100
        );
    }

    /// The SVG with every `<text>` element removed.
    fn strip_text(svg: &str) -> String {
        let mut out = String::new();
        let mut rest = svg;
        while let Some(i) = rest.find("<text") {
            out.push_str(&rest[..i]);
            let end = rest[i..].find("</text>").unwrap() + i + "</text>".len();
            rest = &rest[end..];
        }
        out.push_str(rest);
        out
    }

    #[test]
    fn the_svg_names_the_embedded_family() {
        let svg = chart("t").to_svg();
        assert!(svg.contains(r#"font-family="DejaVu Sans""#), "{svg}");
        // The embedded font really is that family.
        let mut db = resvg::usvg::fontdb::Database::new();
        db.load_font_data(FONT.to_vec());
        let face = db.faces().next().unwrap();
        assert!(face.families.iter().any(|(name, _)| name == FONT_FAMILY));
    }
}
