//! CPU pictures for reports without a browser: a `Scene` of flat 2D primitives, drawn either as
//! SVG text or as a PNG (tiny-skia), and the two things drawn into scenes: charts of a model's
//! quality and shaded views of a shape (mode pictures). No GPU, no I/O; deterministic.

pub mod chart;
pub mod raster;
pub mod scene;
pub mod surface;
pub mod svg;

pub use scene::{Anchor, Item, Rgb, Scene};

/// Why a picture could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("a picture must be 16 to 4096 pixels each way, not {width} x {height}")]
    Size { width: u32, height: u32 },
    #[error("PNG encoding failed: {0}")]
    Png(String),
    #[error("nothing to draw: {0}")]
    Empty(String),
}

/// The two output formats of every picture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PictureFormat {
    Png,
    Svg,
}

impl PictureFormat {
    pub fn content_type(self) -> &'static str {
        match self {
            PictureFormat::Png => "image/png",
            PictureFormat::Svg => "image/svg+xml",
        }
    }

    pub fn extension(self) -> &'static str {
        match self {
            PictureFormat::Png => "png",
            PictureFormat::Svg => "svg",
        }
    }
}

/// Draws `scene` in `format`: SVG text or PNG bytes.
pub fn encode(scene: &Scene, format: PictureFormat) -> Result<Vec<u8>, RenderError> {
    match format {
        PictureFormat::Svg => Ok(svg::to_svg(scene).into_bytes()),
        PictureFormat::Png => raster::to_png(scene),
    }
}
