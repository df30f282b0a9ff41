//! A `Scene` as an SVG 1.1 document. Written as text: the primitives map one to one onto SVG
//! elements, so no SVG library would save code.

use std::fmt::Write;

use super::scene::{Anchor, Item, Scene};

/// The SVG document of `scene` (UTF-8; labels are escaped).
pub fn to_svg(scene: &Scene) -> String {
    let mut s = String::with_capacity(256 + 96 * scene.items.len());
    let (w, h) = (scene.width, scene.height);
    let _ = write!(
        s,
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" \
         version=\"1.1\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" \
         font-family=\"DejaVu Sans, Helvetica, Arial, sans-serif\">\n<rect width=\"{w}\" \
         height=\"{h}\" fill=\"{}\"/>\n",
        scene.background.hex()
    );
    for item in &scene.items {
        match item {
            Item::Polygon {
                points,
                fill,
                stroke,
            } => {
                let _ = write!(
                    s,
                    "<polygon points=\"{}\" fill=\"{}\"",
                    pts(points),
                    fill.hex()
                );
                if let Some((c, width)) = stroke {
                    let _ = write!(
                        s,
                        " stroke=\"{}\" stroke-width=\"{}\" stroke-linejoin=\"round\"",
                        c.hex(),
                        num(*width)
                    );
                }
                s.push_str("/>\n");
            }
            Item::Polyline {
                points,
                color,
                width,
                dash,
            } => {
                let _ = write!(
                    s,
                    "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{}\" \
                     stroke-linejoin=\"round\" stroke-linecap=\"round\"",
                    pts(points),
                    color.hex(),
                    num(*width)
                );
                if let Some([on, off]) = dash {
                    let _ = write!(s, " stroke-dasharray=\"{} {}\"", num(*on), num(*off));
                }
                s.push_str("/>\n");
            }
            Item::Rect { x, y, w, h, fill } => {
                let _ = writeln!(
                    s,
                    "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"{}\"/>",
                    num(*x),
                    num(*y),
                    num(w.max(0.0)),
                    num(h.max(0.0)),
                    fill.hex()
                );
            }
            Item::Circle { center, r, fill } => {
                let _ = writeln!(
                    s,
                    "<circle cx=\"{}\" cy=\"{}\" r=\"{}\" fill=\"{}\"/>",
                    num(center[0]),
                    num(center[1]),
                    num(*r),
                    fill.hex()
                );
            }
            Item::Text {
                x,
                y,
                text,
                size,
                anchor,
                color,
                vertical,
            } => {
                let anchor = match anchor {
                    Anchor::Start => "start",
                    Anchor::Middle => "middle",
                    Anchor::End => "end",
                };
                let _ = write!(
                    s,
                    "<text x=\"{}\" y=\"{}\" font-size=\"{}\" text-anchor=\"{anchor}\" fill=\"{}\"",
                    num(*x),
                    num(*y),
                    num(*size),
                    color.hex()
                );
                if *vertical {
                    let _ = write!(s, " transform=\"rotate(-90 {} {})\"", num(*x), num(*y));
                }
                let _ = writeln!(s, ">{}</text>", escape(text));
            }
        }
    }
    s.push_str("</svg>\n");
    s
}

/// Two decimals are a hundredth of a pixel: finer than any display.
fn num(v: f64) -> String {
    let r = (v * 100.0).round() / 100.0;
    if r == r.trunc() {
        format!("{}", r as i64)
    } else {
        format!("{r}")
    }
}

fn pts(points: &[[f64; 2]]) -> String {
    let mut s = String::with_capacity(points.len() * 14);
    for (i, p) in points.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        let _ = write!(s, "{},{}", num(p[0]), num(p[1]));
    }
    s
}

fn escape(text: &str) -> String {
    let mut s = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => s.push_str("&amp;"),
            '<' => s.push_str("&lt;"),
            '>' => s.push_str("&gt;"),
            '"' => s.push_str("&quot;"),
            c if c.is_control() => {}
            c => s.push(c),
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::scene::Rgb;

    #[test]
    fn labels_are_escaped_and_numbers_short() {
        let mut scene = Scene::new(100, 50);
        scene.text(1.0, 2.5, "a<b & \"c\"", 12.0, Anchor::Start);
        scene.line([0.0, 0.0], [1.0 / 3.0, 2.0], Rgb::BLACK, 1.0);
        let s = to_svg(&scene);
        assert!(s.contains(">a&lt;b &amp; &quot;c&quot;</text>"), "{s}");
        assert!(s.contains("points=\"0,0 0.33,2\""), "{s}");
        assert!(s.ends_with("</svg>\n"));
    }
}
