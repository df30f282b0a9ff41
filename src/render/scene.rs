//! The picture model both backends draw: a canvas size, a background and primitives in pixel
//! coordinates (origin top left, y down), painted in order.

/// An sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    pub const WHITE: Rgb = Rgb(255, 255, 255);
    pub const BLACK: Rgb = Rgb(0, 0, 0);
    pub const GREY: Rgb = Rgb(120, 120, 120);
    pub const LIGHT: Rgb = Rgb(225, 225, 225);

    /// `#rrggbb`.
    pub fn hex(self) -> String {
        format!("#{:02x}{:02x}{:02x}", self.0, self.1, self.2)
    }

    /// Multiplies each channel by `f` (0..1, clamped), for shading.
    pub fn scaled(self, f: f64) -> Rgb {
        let f = f.clamp(0.0, 1.0);
        let s = |c: u8| (f64::from(c) * f).round() as u8;
        Rgb(s(self.0), s(self.1), s(self.2))
    }
}

/// Horizontal alignment of a text label at its point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Anchor {
    Start,
    Middle,
    End,
}

/// One primitive, in pixels.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// A filled polygon, optionally outlined (the outline in the fill colour hides the hairline
    /// seams between adjacent triangles of a shaded surface).
    Polygon {
        points: Vec<[f64; 2]>,
        fill: Rgb,
        stroke: Option<(Rgb, f64)>,
    },
    /// An open polyline of `width` pixels, dashed when `dash` is set (on, off lengths).
    Polyline {
        points: Vec<[f64; 2]>,
        color: Rgb,
        width: f64,
        dash: Option<[f64; 2]>,
    },
    /// An axis-aligned rectangle, filled.
    Rect {
        x: f64,
        y: f64,
        w: f64,
        h: f64,
        fill: Rgb,
    },
    /// A filled disc.
    Circle { center: [f64; 2], r: f64, fill: Rgb },
    /// A single line of ASCII text with its baseline at `y`; `vertical` turns it 90 degrees
    /// counter-clockwise about its point (a y-axis label).
    Text {
        x: f64,
        y: f64,
        text: String,
        size: f64,
        anchor: Anchor,
        color: Rgb,
        vertical: bool,
    },
}

/// A picture: size in pixels, background, primitives in painting order.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub width: u32,
    pub height: u32,
    pub background: Rgb,
    pub items: Vec<Item>,
}

impl Scene {
    pub fn new(width: u32, height: u32) -> Scene {
        Scene {
            width,
            height,
            background: Rgb::WHITE,
            items: Vec::new(),
        }
    }

    pub fn push(&mut self, item: Item) {
        self.items.push(item);
    }

    /// A text label of the default colour, horizontal.
    pub fn text(&mut self, x: f64, y: f64, text: impl Into<String>, size: f64, anchor: Anchor) {
        self.push(Item::Text {
            x,
            y,
            text: text.into(),
            size,
            anchor,
            color: Rgb(40, 40, 40),
            vertical: false,
        });
    }

    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], color: Rgb, width: f64) {
        self.push(Item::Polyline {
            points: vec![a, b],
            color,
            width,
            dash: None,
        });
    }
}
