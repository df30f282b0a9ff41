//! Why a label image could not become a surface: one variant per thing a client can fix, each
//! with its own stable code (the API's problem+json `code`).

/// A label image that cannot be read or gives no surface.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImageError {
    /// The bytes are neither NIfTI-1, NIfTI-2 nor NRRD (plain or gzip).
    #[error("not a NIfTI-1, NIfTI-2 or NRRD image")]
    NotAnImage,
    /// The file ends inside its header.
    #[error("the {format} header is cut off: {needed} bytes needed, {got} present")]
    Truncated {
        format: &'static str,
        needed: u64,
        got: u64,
    },
    /// A header field is missing or malformed.
    #[error("bad {format} header: {message}")]
    BadHeader {
        format: &'static str,
        message: String,
    },
    /// Well-formed but outside what a label image for surface extraction can be.
    #[error("unsupported {format} image: {message}")]
    Unsupported {
        format: &'static str,
        message: String,
    },
    /// A datatype (NIfTI code or NRRD type) that is unknown or not a real scalar.
    #[error("{format} datatype {datatype} is not supported; use an integer or float label type")]
    BadDatatype {
        format: &'static str,
        datatype: String,
    },
    /// A dimension of zero voxels.
    #[error("the image has zero voxels along an axis (dimensions {dims:?})")]
    ZeroSized { dims: Vec<u64> },
    /// More voxels (or decompressed bytes) than this server accepts.
    #[error("the image has {got} {what}, more than the limit of {limit}")]
    TooLarge {
        what: &'static str,
        got: u64,
        limit: u64,
    },
    /// The header promises more voxel data than the file holds.
    #[error(
        "the header promises {expected} bytes of voxel data but the file holds {got}: the header lies or the file is truncated"
    )]
    DataLength { expected: u64, got: u64 },
    /// The gzip stream is corrupt.
    #[error("the compressed voxel data is corrupt: {message}")]
    Compression { message: String },
    /// The voxel-to-world transform has NaN/infinite entries or is not invertible.
    #[error("the voxel-to-world transform is unusable: {message}")]
    BadTransform { message: String },
    /// No voxel carries the label asked for.
    #[error("{}", empty_label_message(*label, labels))]
    EmptyLabel {
        label: Option<f64>,
        /// The non-zero labels the image does hold (at most 64 shown).
        labels: Vec<f64>,
    },
    /// A mask option out of range (smoothing width).
    #[error("{0}")]
    BadOption(String),
}

fn empty_label_message(label: Option<f64>, labels: &[f64]) -> String {
    let found = if labels.is_empty() {
        "the image holds no non-zero voxel".to_string()
    } else {
        let list: Vec<String> = labels.iter().map(|v| format!("{v}")).collect();
        format!("labels present: {}", list.join(", "))
    };
    match label {
        Some(l) => format!("no voxel has label {l}; {found}"),
        None => format!("the mask is empty: {found}"),
    }
}

impl ImageError {
    /// The stable machine-readable code of this error.
    pub fn code(&self) -> &'static str {
        match self {
            ImageError::NotAnImage => "image_unknown_format",
            ImageError::Truncated { .. } => "image_truncated",
            ImageError::BadHeader { .. } => "image_bad_header",
            ImageError::Unsupported { .. } => "image_unsupported",
            ImageError::BadDatatype { .. } => "image_bad_datatype",
            ImageError::ZeroSized { .. } => "image_zero_size",
            ImageError::TooLarge { .. } => "image_too_large",
            ImageError::DataLength { .. } => "image_data_length",
            ImageError::Compression { .. } => "image_bad_compression",
            ImageError::BadTransform { .. } => "image_bad_transform",
            ImageError::EmptyLabel { .. } => "image_empty_label",
            ImageError::BadOption(_) => "image_bad_option",
        }
    }

    pub(crate) fn bad_header(format: &'static str, message: impl Into<String>) -> ImageError {
        ImageError::BadHeader {
            format,
            message: message.into(),
        }
    }

    pub(crate) fn unsupported(format: &'static str, message: impl Into<String>) -> ImageError {
        ImageError::Unsupported {
            format,
            message: message.into(),
        }
    }
}
