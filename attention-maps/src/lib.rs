//! # attention-maps
//!
//! Interpretable maps: what the projector lets the agent see, drawn over the picture
//! (`policy-tools maps`; [`request`] is one run of it). Named for attention maps: the
//! simulator's maps are occupancy grids, a different thing.
//!
//! With PAP the only scene information the GRU receives is K softmax maps over the patches; LPR
//! gives D values per patch, drawn as their magnitude (L2 norm); CAP's attention weights are
//! drawn averaged over heads, labelled as such, since CAP also passes the pooled values. Every
//! number drawn is computed by policy-core, the code the controller runs: PAP and LPR/PCA maps
//! are [`policy_core::Projected::bottleneck`] (or the bottleneck a bridge log carries), CAP's
//! are [`policy_core::Model::cap_attention_map`]. SAP has no per-patch map: refused.
//!
//! Pictures: the map, upsampled to the picture (one colour per patch, or bilinear), in viridis
//! from 0 to the map's largest patch value, blended over the picture in grey; a legend strip
//! under it (colour bar, ticks, a title line in a built-in bitmap font); a contact sheet of a
//! frame's K maps side by side; and a caption `.txt` with every number behind the picture.
//!
//! Token order (the ViT crate's `vit::DenseTokens`): patch tokens row-major over the
//! grid, then the register/storage tokens. Register tokens have no place on the picture: they
//! are not drawn; their values are listed in each frame's caption (`.txt`) and their total
//! attention (PAP, CAP) or largest magnitude (LPR) is in the legend line.

pub mod render;
pub mod request;
pub mod sources;

use std::fmt;
use std::path::{Path, PathBuf};

use image::RgbImage;
use policy_core::maps::MapError;
use policy_core::{Features, Model, Projector};

use render::{Rect, Upsample};
use vit::VitError;

#[derive(Debug)]
pub enum MapsError {
    Io {
        path: PathBuf,
        message: String,
    },
    /// An image that cannot be decoded or encoded.
    Image {
        path: PathBuf,
        message: String,
    },
    /// The blob's projector has no per-patch map.
    NoMaps {
        projector: &'static str,
    },
    Blob(String),
    /// Features, a log or a grid that do not fit the model.
    Input(String),
    Usage(String),
    Vit(VitError),
    /// policy-core refused the frame.
    Step(String),
}

impl fmt::Display for MapsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MapsError::Io { path, message } => write!(f, "{}: {message}", path.display()),
            MapsError::Image { path, message } => {
                write!(f, "image {}: {message}", path.display())
            }
            MapsError::NoMaps { projector } => write!(
                f,
                "the blob's projector is {projector}: it has no per-patch map to draw \
                 (maps exist for PAP, LPR, PCA and CAP)"
            ),
            MapsError::Blob(m) => write!(f, "blob: {m}"),
            MapsError::Input(m) => write!(f, "{m}"),
            MapsError::Usage(m) => write!(f, "usage: {m}"),
            MapsError::Vit(e) => write!(f, "{e}"),
            MapsError::Step(m) => write!(f, "policy-core refused the frame: {m}"),
        }
    }
}

impl std::error::Error for MapsError {}

impl From<VitError> for MapsError {
    fn from(e: VitError) -> Self {
        MapsError::Vit(e)
    }
}

impl From<MapError> for MapsError {
    fn from(e: MapError) -> Self {
        match e {
            MapError::NotCrossAttention { projector } => MapsError::NoMaps { projector },
            MapError::Step(s) => MapsError::Step(s.to_string()),
        }
    }
}

/// What a map's values are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapKind {
    /// PAP: the softmax maps the GRU receives, one per query.
    PapSoftmax,
    /// LPR or PCA: the L2 norm of each patch's `dim` values (one map).
    Magnitude { projector: &'static str, dim: usize },
    /// CAP: attention weights averaged over `heads`; CAP also passes values, so this is where
    /// it looks, not all it receives.
    CapHeadMean { heads: usize },
}

impl MapKind {
    /// What the model's projector offers, or why it has no map.
    pub fn of(model: &Model<'_>) -> Result<MapKind, MapsError> {
        match model.config().projector {
            Projector::PureAttention { .. } => Ok(MapKind::PapSoftmax),
            p @ Projector::LinearPatchwise { dim } => Ok(MapKind::Magnitude {
                projector: p.name(),
                dim,
            }),
            p @ Projector::Pca { components } => Ok(MapKind::Magnitude {
                projector: p.name(),
                dim: components,
            }),
            Projector::CrossAttention { heads, .. } => Ok(MapKind::CapHeadMean { heads }),
            p @ (Projector::SelfAttention { .. } | Projector::Lidar { .. }) => {
                Err(MapsError::NoMaps {
                    projector: p.name(),
                })
            }
        }
    }

    /// Sentence for the caption.
    pub fn describe(&self) -> String {
        match self {
            MapKind::PapSoftmax => "PAP attention map (softmax over the tokens; the GRU \
                                    receives exactly these values)"
                .into(),
            MapKind::Magnitude { projector, dim } => format!(
                "{}: L2 norm of each patch's {dim} projected values",
                projector.to_uppercase()
            ),
            MapKind::CapHeadMean { heads } => format!(
                "CAP attention weights averaged over its {heads} heads (CAP also passes the \
                 pooled values: this shows where it looks, not all it receives)"
            ),
        }
    }

    fn legend_title(&self, k: usize, count: usize) -> String {
        match self {
            MapKind::PapSoftmax => format!("PAP {}/{count} SOFTMAX", k + 1),
            MapKind::Magnitude { projector, dim } => format!("{projector} |V| D={dim}"),
            MapKind::CapHeadMean { heads } => format!("CAP {}/{count} MEAN {heads} HEADS", k + 1),
        }
    }
}

/// `count` maps of `tokens` values each (query-major), in token order.
#[derive(Clone, Debug, PartialEq)]
pub struct TokenMaps {
    pub kind: MapKind,
    pub tokens: usize,
    pub values: Vec<f32>,
}

impl TokenMaps {
    pub fn count(&self) -> usize {
        self.values.len().checked_div(self.tokens).unwrap_or(0)
    }

    pub fn map(&self, k: usize) -> &[f32] {
        self.values
            .get(k * self.tokens..(k + 1) * self.tokens)
            .unwrap_or(&[])
    }
}

fn scratch_for(model: &Model<'_>) -> Vec<f32> {
    vec![0.0; model.requirements().scratch_f32]
}

/// Maps of one whole frame (P x E), computed by policy-core.
pub fn maps_from_features(
    model: &Model<'_>,
    features: Features<'_>,
) -> Result<TokenMaps, MapsError> {
    let kind = MapKind::of(model)?;
    let c = model.config();
    let mut scratch = scratch_for(model);
    let values = match kind {
        MapKind::CapHeadMean { .. } => {
            let mut out = vec![0.0; model.cap_map_len()];
            model.cap_attention_map(&mut scratch, features, &mut out)?;
            out
        }
        _ => {
            let projected = model
                .project(&mut scratch, features)
                .map_err(|e| MapsError::Step(e.to_string()))?;
            return maps_from_bottleneck(model, projected.bottleneck());
        }
    };
    Ok(TokenMaps {
        kind,
        tokens: c.tokens,
        values,
    })
}

/// Maps from a bottleneck computed elsewhere (what a bridge log carries): PAP's maps as they
/// are, LPR/PCA's per-token magnitudes. CAP's bottleneck holds pooled values, not weights.
pub fn maps_from_bottleneck(model: &Model<'_>, bottleneck: &[f32]) -> Result<TokenMaps, MapsError> {
    let kind = MapKind::of(model)?;
    let c = model.config();
    let expected = c.bottleneck();
    if bottleneck.len() != expected {
        return Err(MapsError::Input(format!(
            "bottleneck has {} values, the blob's {} projector produces {expected}",
            bottleneck.len(),
            c.projector.name()
        )));
    }
    if let Some(i) = bottleneck.iter().position(|x| !x.is_finite()) {
        return Err(MapsError::Input(format!(
            "bottleneck value {i} is NaN or Inf"
        )));
    }
    let values = match kind {
        MapKind::PapSoftmax => bottleneck.to_vec(),
        MapKind::Magnitude { dim, .. } => bottleneck
            .chunks_exact(dim.max(1))
            .map(|v| v.iter().map(|x| x * x).sum::<f32>().sqrt())
            .collect(),
        MapKind::CapHeadMean { .. } => {
            return Err(MapsError::Input(
                "a CAP bottleneck holds pooled values, not attention weights: draw CAP maps \
                 from features (images, --features, or feature chunks in a bridge log)"
                    .into(),
            ))
        }
    };
    Ok(TokenMaps {
        kind,
        tokens: c.tokens,
        values,
    })
}

/// Where the tokens sit: `patches` tokens fill a `rows x cols` grid row-major (only the last
/// row may be partial), then `registers` tokens that have no place on the picture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub rows: usize,
    pub cols: usize,
    pub patches: usize,
    pub registers: usize,
}

impl Layout {
    /// `grid` given, or the square root of the patch count when it is a square.
    pub fn new(
        tokens: usize,
        grid: Option<(usize, usize)>,
        registers: usize,
    ) -> Result<Layout, MapsError> {
        let patches = tokens
            .checked_sub(registers)
            .filter(|&p| p > 0)
            .ok_or_else(|| {
                MapsError::Input(format!(
                    "{registers} register tokens leave no patch of the model's {tokens} tokens"
                ))
            })?;
        let (rows, cols) = match grid {
            Some(g) => g,
            None => {
                let side = (patches as f64).sqrt().round() as usize;
                if side * side != patches {
                    return Err(MapsError::Input(format!(
                        "{patches} patch tokens ({tokens} tokens - {registers} registers) are \
                         not a square grid: give --grid HxW (and --registers)"
                    )));
                }
                (side, side)
            }
        };
        if rows == 0 || cols == 0 || rows * cols < patches || (rows - 1) * cols >= patches {
            return Err(MapsError::Input(format!(
                "a {rows}x{cols} grid does not hold {patches} patch tokens ({tokens} tokens - \
                 {registers} registers) with only its last row partial"
            )));
        }
        Ok(Layout {
            rows,
            cols,
            patches,
            registers,
        })
    }

    /// One cell per grid position: the patch's value, `None` past the last patch.
    pub fn cells(&self, map: &[f32]) -> Vec<Option<f32>> {
        (0..self.rows * self.cols)
            .map(|i| (i < self.patches).then(|| map.get(i).copied()).flatten())
            .collect()
    }

    pub fn register_values<'a>(&self, map: &'a [f32]) -> &'a [f32] {
        map.get(self.patches..).unwrap_or(&[])
    }
}

/// Parses `HxW` (rows x columns of patches).
pub fn parse_grid(s: &str) -> Result<(usize, usize), String> {
    let (h, w) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("grid `{s}` is not HxW"))?;
    let h: usize = h.trim().parse().map_err(|_| format!("grid `{s}`: bad H"))?;
    let w: usize = w.trim().parse().map_err(|_| format!("grid `{s}`: bad W"))?;
    if h == 0 || w == 0 {
        return Err(format!("grid `{s}` has a zero side"));
    }
    Ok((h, w))
}

/// The picture a frame's maps are drawn over, and where the patch grid lies on it.
#[derive(Clone, Debug)]
pub struct Picture {
    pub image: RgbImage,
    pub grid: Rect,
    /// What the picture is, for the caption.
    pub note: String,
}

#[derive(Clone, Copy, Debug)]
pub struct DrawOptions {
    /// Opacity of the colour over the picture.
    pub alpha: f32,
    pub upsample: Upsample,
    /// One colour scale for all of a frame's maps instead of one per map.
    pub shared_scale: bool,
}

impl Default for DrawOptions {
    fn default() -> Self {
        DrawOptions {
            alpha: 0.6,
            upsample: Upsample::Nearest,
            shared_scale: false,
        }
    }
}

/// A frame's pictures: one per map (with its legend), the contact sheet, and the caption.
pub struct Drawn {
    pub maps: Vec<RgbImage>,
    pub sheet: RgbImage,
    pub caption: String,
}

/// Draws every map of a frame over `picture`.
pub fn draw(
    maps: &TokenMaps,
    layout: &Layout,
    picture: &Picture,
    opts: &DrawOptions,
    name: &str,
) -> Drawn {
    let count = maps.count();
    let patch_max = |k: usize| {
        maps.map(k)
            .iter()
            .take(layout.patches)
            .copied()
            .fold(0.0f32, f32::max)
    };
    let shared = (0..count).map(patch_max).fold(0.0f32, f32::max);
    let mut caption = format!(
        "{name}: {}\npicture: {}\ngrid {}x{} patches ({} patch tokens, row-major), {} register \
         tokens (not drawn; values below)\ncolour: viridis from 0 to the scale value, {}, over the picture in grey\n",
        maps.kind.describe(),
        picture.note,
        layout.rows,
        layout.cols,
        layout.patches,
        layout.registers,
        if opts.shared_scale {
            "one scale for all maps of the frame"
        } else {
            "one scale per map"
        }
    );
    let base = render::greyscale(&picture.image);
    let mut pictures = Vec::with_capacity(count);
    for k in 0..count {
        let map = maps.map(k);
        let hi = if opts.shared_scale {
            shared
        } else {
            patch_max(k)
        };
        let mut img = base.clone();
        render::blend_map(
            &mut img,
            picture.grid,
            (layout.rows, layout.cols),
            &layout.cells(map),
            hi,
            opts.alpha,
            opts.upsample,
        );
        let regs = layout.register_values(map);
        let mut title = maps.kind.legend_title(k, count);
        if !regs.is_empty() {
            let (label, v) = match maps.kind {
                MapKind::Magnitude { .. } => ("REG MAX", regs.iter().copied().fold(0.0, f32::max)),
                _ => ("REG", regs.iter().sum::<f32>()),
            };
            title.push_str(&format!(" {label} {}", render::format_value(v)));
        }
        let legend = render::legend(img.width(), &title, hi);
        pictures.push(render::stack(&img, &legend));

        let patches = &map[..layout.patches.min(map.len())];
        let (arg, peak) = patches
            .iter()
            .enumerate()
            .fold(
                (0, f32::NEG_INFINITY),
                |b, (i, &v)| if v > b.1 { (i, v) } else { b },
            );
        caption.push_str(&format!(
            "map {}: scale 0..{hi:.6}, patch peak {peak:.6} at row {} col {} (token {arg}), \
             sum over patches {:.6}, registers [{}]\n",
            k + 1,
            arg / layout.cols.max(1),
            arg % layout.cols.max(1),
            patches.iter().sum::<f32>(),
            regs.iter()
                .map(|v| format!("{v:.6}"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let sheet = render::contact_sheet(&pictures, 4);
    Drawn {
        maps: pictures,
        sheet,
        caption,
    }
}

/// Writes `STEM_map{k}.png` (k from 1), `STEM_sheet.png` and `STEM.txt` into `dir`; returns
/// the paths in that order.
pub fn write_drawn(dir: &Path, stem: &str, drawn: &Drawn) -> Result<Vec<PathBuf>, MapsError> {
    let mut written = Vec::new();
    let save = |img: &RgbImage, path: PathBuf| -> Result<PathBuf, MapsError> {
        let err = |m: String| MapsError::Image {
            path: path.clone(),
            message: m,
        };
        let file = std::fs::File::create(&path).map_err(|e| err(e.to_string()))?;
        // Best compression: a map over a noisy camera frame compresses poorly otherwise.
        let encoder = image::codecs::png::PngEncoder::new_with_quality(
            std::io::BufWriter::new(file),
            image::codecs::png::CompressionType::Best,
            image::codecs::png::FilterType::Adaptive,
        );
        use image::ImageEncoder;
        encoder
            .write_image(
                img.as_raw(),
                img.width(),
                img.height(),
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| err(e.to_string()))?;
        Ok(path)
    };
    for (k, img) in drawn.maps.iter().enumerate() {
        written.push(save(img, dir.join(format!("{stem}_map{}.png", k + 1)))?);
    }
    written.push(save(&drawn.sheet, dir.join(format!("{stem}_sheet.png")))?);
    let txt = dir.join(format!("{stem}.txt"));
    std::fs::write(&txt, &drawn.caption).map_err(|e| MapsError::Io {
        path: txt.clone(),
        message: e.to_string(),
    })?;
    written.push(txt);
    Ok(written)
}
