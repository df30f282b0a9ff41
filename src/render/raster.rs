//! A `Scene` as a PNG: paths filled and stroked by tiny-skia (anti-aliased), text from the
//! pre-rasterized Noto Sans Mono glyphs (a font rasterizer would need a font file at run time).

use noto_sans_mono_bitmap::{
    FontWeight, RasterHeight, RasterizedChar, get_raster, get_raster_width,
};
use tiny_skia::{
    Color, FillRule, LineCap, LineJoin, Paint, PathBuilder, Pixmap, Rect, Stroke, StrokeDash,
    Transform,
};

use super::RenderError;
use super::scene::{Anchor, Item, Rgb, Scene};

/// Pixel height of the glyph rasters; other sizes are resampled from it.
const GLYPH_PX: f64 = 16.0;
/// Where the baseline sits in the glyph box, from its top (Noto's ascent share).
const BASELINE: f64 = 0.8;

/// The PNG (8-bit RGBA) of `scene`.
pub fn to_png(scene: &Scene) -> Result<Vec<u8>, RenderError> {
    pixmap(scene)?
        .encode_png()
        .map_err(|e| RenderError::Png(e.to_string()))
}

/// `scene` drawn into an opaque pixmap.
pub fn pixmap(scene: &Scene) -> Result<Pixmap, RenderError> {
    let (w, h) = (scene.width, scene.height);
    if !(16..=4096).contains(&w) || !(16..=4096).contains(&h) {
        return Err(RenderError::Size {
            width: w,
            height: h,
        });
    }
    let mut pm = Pixmap::new(w, h).ok_or(RenderError::Size {
        width: w,
        height: h,
    })?;
    pm.fill(color(scene.background));
    for item in &scene.items {
        match item {
            Item::Polygon {
                points,
                fill,
                stroke,
            } => {
                let Some(path) = path(points, true) else {
                    continue;
                };
                pm.fill_path(
                    &path,
                    &paint(*fill),
                    FillRule::Winding,
                    Transform::identity(),
                    None,
                );
                if let Some((c, width)) = stroke {
                    pm.stroke_path(
                        &path,
                        &paint(*c),
                        &stroke_of(*width, None),
                        Transform::identity(),
                        None,
                    );
                }
            }
            Item::Polyline {
                points,
                color,
                width,
                dash,
            } => {
                if let Some(path) = path(points, false) {
                    pm.stroke_path(
                        &path,
                        &paint(*color),
                        &stroke_of(*width, *dash),
                        Transform::identity(),
                        None,
                    );
                }
            }
            Item::Rect { x, y, w, h, fill } => {
                if let Some(r) = Rect::from_xywh(*x as f32, *y as f32, *w as f32, *h as f32) {
                    pm.fill_rect(r, &paint(*fill), Transform::identity(), None);
                }
            }
            Item::Circle { center, r, fill } => {
                if let Some(c) =
                    PathBuilder::from_circle(center[0] as f32, center[1] as f32, *r as f32)
                {
                    pm.fill_path(
                        &c,
                        &paint(*fill),
                        FillRule::Winding,
                        Transform::identity(),
                        None,
                    );
                }
            }
            Item::Text {
                x,
                y,
                text,
                size,
                anchor,
                color,
                vertical,
            } => draw_text(&mut pm, *x, *y, text, *size, *anchor, *color, *vertical),
        }
    }
    Ok(pm)
}

fn color(c: Rgb) -> Color {
    Color::from_rgba8(c.0, c.1, c.2, 255)
}

fn paint(c: Rgb) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(color(c));
    p.anti_alias = true;
    p
}

fn stroke_of(width: f64, dash: Option<[f64; 2]>) -> Stroke {
    Stroke {
        width: width as f32,
        line_cap: LineCap::Round,
        line_join: LineJoin::Round,
        dash: dash.and_then(|[on, off]| StrokeDash::new(vec![on as f32, off as f32], 0.0)),
        ..Stroke::default()
    }
}

fn path(points: &[[f64; 2]], close: bool) -> Option<tiny_skia::Path> {
    let (first, rest) = points.split_first()?;
    let mut pb = PathBuilder::new();
    pb.move_to(first[0] as f32, first[1] as f32);
    for p in rest {
        pb.line_to(p[0] as f32, p[1] as f32);
    }
    if close {
        pb.close();
    }
    pb.finish()
}

/// Width in pixels of `text` at `size` (monospace).
pub fn text_width(text: &str, size: f64) -> f64 {
    let advance = get_raster_width(FontWeight::Regular, RasterHeight::Size16) as f64;
    text.chars().count() as f64 * advance * size / GLYPH_PX
}

/// Blends the glyphs of `text` onto the opaque pixmap, each glyph's coverage resampled by area
/// from the 16 px raster to `size`.
#[allow(clippy::too_many_arguments)]
fn draw_text(
    pm: &mut Pixmap,
    x: f64,
    y: f64,
    text: &str,
    size: f64,
    anchor: Anchor,
    c: Rgb,
    vertical: bool,
) {
    let scale = (size / GLYPH_PX).clamp(0.25, 8.0);
    let total = text_width(text, size);
    let shift = match anchor {
        Anchor::Start => 0.0,
        Anchor::Middle => total / 2.0,
        Anchor::End => total,
    };
    let advance = get_raster_width(FontWeight::Regular, RasterHeight::Size16) as f64;
    let (pw, ph) = (pm.width() as i64, pm.height() as i64);
    let data = pm.data_mut();
    let mut blend = |px: i64, py: i64, a: f64| {
        if a <= 0.0 || px < 0 || py < 0 || px >= pw || py >= ph {
            return;
        }
        let i = ((py * pw + px) * 4) as usize;
        for (k, v) in [c.0, c.1, c.2].into_iter().enumerate() {
            let old = f64::from(data[i + k]);
            data[i + k] = (old + (f64::from(v) - old) * a).round() as u8;
        }
    };
    let dst_w = (advance * scale).ceil() as i64;
    let dst_h = (GLYPH_PX * scale).ceil() as i64;
    for (n, ch) in text.chars().enumerate() {
        let ch = if ch.is_ascii() && !ch.is_ascii_control() {
            ch
        } else {
            '?'
        };
        let Some(glyph) = get_raster(ch, FontWeight::Regular, RasterHeight::Size16) else {
            continue;
        };
        // Offset along the text direction of this glyph's box, and of its top across it.
        let along = -shift + n as f64 * advance * scale;
        let across = -BASELINE * GLYPH_PX * scale;
        for dy in 0..dst_h {
            for dx in 0..dst_w {
                let a = coverage(&glyph, dx, dy, scale) / 255.0;
                if a <= 0.0 {
                    continue;
                }
                let (gx, gy) = (along + dx as f64, across + dy as f64);
                // Vertical text turns counter-clockwise: along the text is up the picture.
                let (px, py) = if vertical {
                    (x + gy, y - gx)
                } else {
                    (x + gx, y + gy)
                };
                blend(px.round() as i64, py.round() as i64, a);
            }
        }
    }
}

/// Mean coverage (0..255) of the raster area under destination pixel (dx, dy).
fn coverage(glyph: &RasterizedChar, dx: i64, dy: i64, scale: f64) -> f64 {
    let (x0, x1) = (dx as f64 / scale, (dx + 1) as f64 / scale);
    let (y0, y1) = (dy as f64 / scale, (dy + 1) as f64 / scale);
    let (mut sum, mut n) = (0.0, 0.0);
    let mut sy = y0.floor() as i64;
    while (sy as f64) < y1 {
        let mut sx = x0.floor() as i64;
        while (sx as f64) < x1 {
            let v = match (usize::try_from(sx), usize::try_from(sy)) {
                (Ok(x), Ok(y)) => glyph.pixel(x, y).unwrap_or(0),
                _ => 0,
            };
            sum += f64::from(v);
            n += 1.0;
            sx += 1;
        }
        sy += 1;
    }
    if n > 0.0 { sum / n } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_and_shapes_land_where_placed() {
        let mut scene = Scene::new(64, 32);
        scene.push(Item::Rect {
            x: 0.0,
            y: 0.0,
            w: 8.0,
            h: 8.0,
            fill: Rgb(255, 0, 0),
        });
        scene.text(20.0, 24.0, "A", 16.0, Anchor::Start);
        let pm = pixmap(&scene).unwrap();
        let px = |x: u32, y: u32| pm.pixel(x, y).unwrap().demultiply();
        let red = px(3, 3);
        assert_eq!((red.red(), red.green(), red.blue()), (255, 0, 0));
        assert_eq!(px(60, 2).red(), 255, "background stays white");
        // Some pixel of the glyph box is dark.
        let dark = (20..30)
            .flat_map(|x| (10..26).map(move |y| (x, y)))
            .any(|(x, y)| px(x, y).green() < 128);
        assert!(dark, "the letter was drawn");
    }

    #[test]
    fn absurd_sizes_are_refused() {
        assert!(matches!(
            to_png(&Scene::new(1, 10_000)),
            Err(RenderError::Size { .. })
        ));
    }
}
