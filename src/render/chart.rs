//! Charts of a model's quality as scenes: explained variance (bars and the cumulative line), the
//! description-length history, and generalization / specificity / compactness against the
//! number of modes, initial against optimized correspondence with their standard errors (the
//! paper's Figure 21).

use super::RenderError;
use super::raster::text_width;
use super::scene::{Anchor, Item, Rgb, Scene};

/// Initial (identity) correspondence.
pub const BLUE: Rgb = Rgb(52, 101, 164);
/// Optimized correspondence.
pub const ORANGE: Rgb = Rgb(222, 110, 30);

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Polyline with a dot per point.
    Line,
    /// One bar per point, from zero.
    Bars,
}

/// One data series: points (x, y), optional symmetric error (same length), drawn as error bars.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub label: String,
    pub color: Rgb,
    pub points: Vec<[f64; 2]>,
    pub error: Option<Vec<f64>>,
    pub style: Style,
}

/// A chart with axes, ticks, labels and a legend.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Ticks on the x axis only at whole numbers (mode counts, iterations).
    pub integer_x: bool,
}

/// A point of a quality curve: (modes, value, standard error).
pub type MeasurePoint = (usize, f64, f64);

/// Explained variance per mode (bars, %) with its cumulative sum (line, %).
pub fn variance(explained: &[f64]) -> Chart {
    let bars: Vec<[f64; 2]> = explained
        .iter()
        .enumerate()
        .map(|(k, v)| [(k + 1) as f64, 100.0 * v])
        .collect();
    let mut sum = 0.0;
    let cumulative = explained
        .iter()
        .enumerate()
        .map(|(k, v)| {
            sum += 100.0 * v;
            [(k + 1) as f64, sum]
        })
        .collect();
    Chart {
        title: "Explained variance".into(),
        x_label: "mode".into(),
        y_label: "variance (%)".into(),
        series: vec![
            Series {
                label: "per mode".into(),
                color: BLUE,
                points: bars,
                error: None,
                style: Style::Bars,
            },
            Series {
                label: "cumulative".into(),
                color: ORANGE,
                points: cumulative,
                error: None,
                style: Style::Line,
            },
        ],
        integer_x: true,
    }
}

/// Description length at every iteration of the optimization, the initial value first.
pub fn description_length(history: &[f64]) -> Chart {
    Chart {
        title: "Description length".into(),
        x_label: "iteration".into(),
        y_label: "DL".into(),
        series: vec![Series {
            label: "DL".into(),
            color: BLUE,
            points: history
                .iter()
                .enumerate()
                .map(|(i, v)| [i as f64, *v])
                .collect(),
            error: None,
            style: Style::Line,
        }],
        integer_x: true,
    }
}

/// A quality measure by number of modes, initial against optimized, with standard errors.
pub fn measure(
    title: &str,
    y_label: &str,
    initial: &[MeasurePoint],
    optimized: &[MeasurePoint],
) -> Chart {
    let series = |label: &str, color: Rgb, pts: &[MeasurePoint]| Series {
        label: label.into(),
        color,
        points: pts.iter().map(|(m, v, _)| [*m as f64, *v]).collect(),
        error: Some(pts.iter().map(|(_, _, e)| *e).collect()),
        style: Style::Line,
    };
    Chart {
        title: title.into(),
        x_label: "number of modes".into(),
        y_label: y_label.into(),
        series: vec![
            series("initial", BLUE, initial),
            series("optimized", ORANGE, optimized),
        ],
        integer_x: true,
    }
}

/// "Nice" tick positions covering [lo, hi]: steps of 1, 2 or 5 times a power of ten, about
/// `target` of them.
pub fn ticks(lo: f64, hi: f64, target: usize, integer: bool) -> Vec<f64> {
    let span = (hi - lo).abs().max(f64::EPSILON * hi.abs().max(1.0));
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let mut step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    if integer {
        step = step.max(1.0).round();
    }
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// A tick label: as few decimals as the step needs.
fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let s = format!("{v:.decimals$}");
    if s == "-0" { "0".into() } else { s }
}

/// The chart drawn on a `width` x `height` canvas.
pub fn draw(chart: &Chart, width: u32, height: u32) -> Result<Scene, RenderError> {
    let finite = |v: f64| v.is_finite();
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    let mut any_bars = false;
    for s in &chart.series {
        any_bars |= s.style == Style::Bars;
        for (i, p) in s.points.iter().enumerate() {
            if !(finite(p[0]) && finite(p[1])) {
                continue;
            }
            let e = s
                .error
                .as_ref()
                .and_then(|e| e.get(i))
                .copied()
                .filter(|e| e.is_finite())
                .unwrap_or(0.0);
            xs.push(p[0]);
            ys.push(p[1] - e);
            ys.push(p[1] + e);
        }
    }
    if xs.is_empty() {
        return Err(RenderError::Empty(format!("`{}` has no data", chart.title)));
    }
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (mut x0, mut x1) = (min(&xs), max(&xs));
    let (mut y0, mut y1) = (min(&ys), max(&ys));
    if any_bars {
        y0 = y0.min(0.0);
        x0 -= 0.6;
        x1 += 0.6;
    }
    if x1 - x0 < 1e-12 {
        x0 -= 1.0;
        x1 += 1.0;
    }
    if y1 - y0 < 1e-12 * y1.abs().max(1.0) {
        let pad = 0.05 * y1.abs().max(1.0);
        y0 -= pad;
        y1 += pad;
    } else {
        let pad = 0.05 * (y1 - y0);
        if !(any_bars && y0 == 0.0) {
            y0 -= pad;
        }
        y1 += pad;
    }

    let (w, h) = (f64::from(width), f64::from(height));
    let mut scene = Scene::new(width, height);
    let (left, right, top, bottom) = (72.0, 16.0, 40.0, 50.0);
    let (pw, ph) = ((w - left - right).max(10.0), (h - top - bottom).max(10.0));
    let sx = |x: f64| left + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| top + ph - (y - y0) / (y1 - y0) * ph;

    scene.text(w / 2.0, 24.0, chart.title.clone(), 16.0, Anchor::Middle);
    let yt = ticks(y0, y1, 6, false);
    let y_step = if yt.len() > 1 {
        yt[1] - yt[0]
    } else {
        (y1 - y0).abs()
    };
    for &t in &yt {
        scene.line([left, sy(t)], [left + pw, sy(t)], Rgb::LIGHT, 1.0);
        scene.text(
            left - 6.0,
            sy(t) + 4.0,
            tick_label(t, y_step),
            11.0,
            Anchor::End,
        );
    }
    let xt = ticks(x0, x1, 8, chart.integer_x);
    let x_step = if xt.len() > 1 { xt[1] - xt[0] } else { 1.0 };
    for &t in &xt {
        scene.line([sx(t), top + ph], [sx(t), top + ph + 4.0], Rgb::GREY, 1.0);
        scene.text(
            sx(t),
            top + ph + 17.0,
            tick_label(t, x_step),
            11.0,
            Anchor::Middle,
        );
    }
    scene.line([left, top], [left, top + ph], Rgb::GREY, 1.0);
    scene.line([left, top + ph], [left + pw, top + ph], Rgb::GREY, 1.0);
    scene.text(
        left + pw / 2.0,
        h - 10.0,
        chart.x_label.clone(),
        12.0,
        Anchor::Middle,
    );
    scene.push(Item::Text {
        x: 16.0,
        y: top + ph / 2.0,
        text: chart.y_label.clone(),
        size: 12.0,
        anchor: Anchor::Middle,
        color: Rgb(40, 40, 40),
        vertical: true,
    });

    let n_bar_series = chart
        .series
        .iter()
        .filter(|s| s.style == Style::Bars)
        .count();
    let bar_w = 0.7 * pw / (x1 - x0) / n_bar_series.max(1) as f64;
    let mut bar_index = 0;
    for s in &chart.series {
        let pts: Vec<[f64; 2]> = s
            .points
            .iter()
            .filter(|p| finite(p[0]) && finite(p[1]))
            .map(|p| [sx(p[0]), sy(p[1])])
            .collect();
        match s.style {
            Style::Bars => {
                let offset = (bar_index as f64 - (n_bar_series as f64 - 1.0) / 2.0) * bar_w;
                for p in &pts {
                    let base = sy(0.0f64.clamp(y0, y1));
                    scene.push(Item::Rect {
                        x: p[0] + offset - bar_w / 2.0,
                        y: p[1].min(base),
                        w: bar_w,
                        h: (base - p[1]).abs(),
                        fill: s.color,
                    });
                }
                bar_index += 1;
            }
            Style::Line => {
                if pts.len() > 1 {
                    scene.push(Item::Polyline {
                        points: pts.clone(),
                        color: s.color,
                        width: 2.0,
                        dash: None,
                    });
                }
                let radius = if pts.len() > 60 { 1.5 } else { 3.0 };
                for p in &pts {
                    scene.push(Item::Circle {
                        center: *p,
                        r: radius,
                        fill: s.color,
                    });
                }
            }
        }
        if let Some(err) = &s.error {
            for (p, e) in s.points.iter().zip(err) {
                if !(finite(p[0]) && finite(p[1]) && e.is_finite()) || *e <= 0.0 {
                    continue;
                }
                let (x, lo, hi) = (sx(p[0]), sy(p[1] - e), sy(p[1] + e));
                scene.line([x, lo], [x, hi], s.color, 1.2);
                scene.line([x - 4.0, lo], [x + 4.0, lo], s.color, 1.2);
                scene.line([x - 4.0, hi], [x + 4.0, hi], s.color, 1.2);
            }
        }
    }

    // Legend, top right inside the plot.
    let mut y = top + 16.0;
    for s in &chart.series {
        let label_w = text_width(&s.label, 11.0);
        let x = left + pw - label_w - 30.0;
        scene.push(Item::Rect {
            x,
            y: y - 8.0,
            w: 14.0,
            h: 8.0,
            fill: s.color,
        });
        scene.text(x + 20.0, y, s.label.clone(), 11.0, Anchor::Start);
        y += 16.0;
    }
    Ok(scene)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(
            ticks(0.0, 10.0, 5, false),
            vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
        );
        assert_eq!(ticks(0.5, 3.5, 8, true), vec![1.0, 2.0, 3.0]);
        let t = ticks(11.36, 11.41, 5, false);
        assert!(
            t.len() >= 3 && t.iter().all(|v| (11.36..=11.41).contains(v)),
            "{t:?}"
        );
    }

    #[test]
    fn a_measure_chart_has_both_series_and_error_bars() {
        let pts = [(1, 2.0, 0.1), (2, 1.5, 0.1)];
        let scene = draw(&measure("Generalization", "mm", &pts, &pts), 640, 400).unwrap();
        let polylines = scene
            .items
            .iter()
            .filter(|i| matches!(i, Item::Polyline { .. }))
            .count();
        // Grid lines, axes, two curves and three strokes per error bar.
        assert!(polylines > 2 + 2 * 2 * 3, "{polylines}");
        assert!(draw(&description_length(&[]), 640, 400).is_err());
    }
}
