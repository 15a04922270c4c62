//! ROS `map_server` maps: a YAML file (`image`, `resolution`, `origin: [x, y, yaw]`,
//! `negate`, `occupied_thresh`, `free_thresh`) next to a PGM (P5 or P2) or PNG image, row 0
//! at the top. Trinary interpretation, as map_server's default: occupancy p = (255 - value)
//! / 255 (inverted by `negate`), occupied above `occupied_thresh`, free below `free_thresh`,
//! unknown in between. Unknown cells are occupied here: the robot never plans into them. A
//! non-zero yaw is refused (map_server ignores it too).

use std::fmt;
use std::path::{Path, PathBuf};

use nalgebra::Vector2;

use super::grid::Grid;

#[derive(Debug)]
pub enum MapError {
    Io(PathBuf, std::io::Error),
    /// A YAML key missing or unreadable.
    Field(PathBuf, &'static str),
    /// The image is not a PGM/PNG this reader understands.
    Image(PathBuf, String),
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MapError::Io(p, e) => write!(f, "{}: {e}", p.display()),
            MapError::Field(p, k) => write!(f, "{}: field `{k}` missing or invalid", p.display()),
            MapError::Image(p, e) => write!(f, "{}: {e}", p.display()),
        }
    }
}

impl std::error::Error for MapError {}

/// The YAML fields map_server reads.
#[derive(Clone, Debug, PartialEq)]
pub struct MapMeta {
    pub image: String,
    pub resolution: f64,
    pub origin: [f64; 3],
    pub negate: bool,
    pub occupied_thresh: f64,
    pub free_thresh: f64,
}

fn value<'a>(yaml: &'a str, key: &str) -> Option<&'a str> {
    yaml.lines().find_map(|l| {
        let l = l.split('#').next()?.trim();
        let (k, v) = l.split_once(':')?;
        (k.trim() == key).then(|| v.trim().trim_matches(|c| c == '"' || c == '\''))
    })
}

/// Parses the flat YAML map_server writes (one `key: value` per line).
pub fn parse_meta(yaml: &str, path: &Path) -> Result<MapMeta, MapError> {
    let field = |k: &'static str| value(yaml, k).ok_or_else(|| MapError::Field(path.into(), k));
    let num = |k: &'static str| {
        field(k)?
            .parse::<f64>()
            .map_err(|_| MapError::Field(path.into(), k))
    };
    let origin: Vec<f64> = field("origin")?
        .trim_matches(|c| c == '[' || c == ']')
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| MapError::Field(path.into(), "origin"))?;
    let origin: [f64; 3] = origin
        .try_into()
        .map_err(|_| MapError::Field(path.into(), "origin"))?;
    if origin[2] != 0.0 {
        return Err(MapError::Field(path.into(), "origin"));
    }
    let negate = match value(yaml, "negate").unwrap_or("0") {
        "0" | "false" => false,
        "1" | "true" => true,
        _ => return Err(MapError::Field(path.into(), "negate")),
    };
    Ok(MapMeta {
        image: field("image")?.to_string(),
        resolution: num("resolution").and_then(|r| {
            if r > 0.0 {
                Ok(r)
            } else {
                Err(MapError::Field(path.into(), "resolution"))
            }
        })?,
        origin,
        negate,
        occupied_thresh: num("occupied_thresh")?,
        free_thresh: num("free_thresh")?,
    })
}

/// A grey image, row 0 at the top.
struct Gray {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
}

fn parse_pgm(bytes: &[u8]) -> Result<Gray, String> {
    // Header tokens: magic, width, height, maxval, separated by whitespace and # comments.
    let mut pos = 0;
    let mut tokens = Vec::new();
    while tokens.len() < 4 {
        while pos < bytes.len() && (bytes[pos].is_ascii_whitespace() || bytes[pos] == b'#') {
            if bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
            } else {
                pos += 1;
            }
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err("truncated PGM header".into());
        }
        tokens.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
    }
    let n = |i: usize| {
        tokens[i]
            .parse::<usize>()
            .map_err(|_| format!("bad PGM header {tokens:?}"))
    };
    let (width, height, maxval) = (n(1)?, n(2)?, n(3)?);
    if maxval == 0 || maxval > 255 {
        return Err(format!("PGM maxval {maxval} (only 8-bit maps)"));
    }
    let scale = |v: usize| (v * 255 / maxval) as u8;
    let pixels: Vec<u8> = match tokens[0].as_str() {
        "P5" => bytes
            .get(pos + 1..pos + 1 + width * height)
            .ok_or("truncated PGM data")?
            .iter()
            .map(|&v| scale(usize::from(v)))
            .collect(),
        "P2" => String::from_utf8_lossy(&bytes[pos..])
            .split_ascii_whitespace()
            .take(width * height)
            .map(|t| t.parse::<usize>().map(scale))
            .collect::<Result<_, _>>()
            .map_err(|_| "bad P2 value")?,
        m => return Err(format!("not a PGM (magic {m})")),
    };
    if pixels.len() != width * height {
        return Err("truncated PGM data".into());
    }
    Ok(Gray {
        width,
        height,
        pixels,
    })
}

fn read_image(path: &Path) -> Result<Gray, MapError> {
    let bytes = std::fs::read(path).map_err(|e| MapError::Io(path.into(), e))?;
    if bytes.starts_with(b"P5") || bytes.starts_with(b"P2") {
        return parse_pgm(&bytes).map_err(|e| MapError::Image(path.into(), e));
    }
    let img = image::load_from_memory(&bytes)
        .map_err(|e| MapError::Image(path.into(), e.to_string()))?
        .into_luma8();
    Ok(Gray {
        width: img.width() as usize,
        height: img.height() as usize,
        pixels: img.into_raw(),
    })
}

/// Loads a map_server YAML and its image.
pub fn load(yaml_path: &Path) -> Result<Grid, MapError> {
    let yaml = std::fs::read_to_string(yaml_path).map_err(|e| MapError::Io(yaml_path.into(), e))?;
    let meta = parse_meta(&yaml, yaml_path)?;
    let image_path = yaml_path
        .parent()
        .unwrap_or(Path::new("."))
        .join(&meta.image);
    let img = read_image(&image_path)?;
    let mut grid = Grid::new(
        img.width,
        img.height,
        meta.resolution,
        Vector2::new(meta.origin[0], meta.origin[1]),
    );
    for row in 0..img.height {
        for col in 0..img.width {
            let v = f64::from(img.pixels[row * img.width + col]);
            let p = if meta.negate {
                v / 255.0
            } else {
                (255.0 - v) / 255.0
            };
            let free = p < meta.free_thresh && p <= meta.occupied_thresh;
            grid.set((col as isize, (img.height - 1 - row) as isize), !free);
        }
    }
    Ok(grid)
}

/// Writes `grid` as `<stem>.yaml` + `<stem>.pgm` (P5; 0 occupied, 254 free), as map_saver does.
pub fn save(grid: &Grid, dir: &Path, stem: &str) -> std::io::Result<PathBuf> {
    let mut pgm = format!("P5\n{} {}\n255\n", grid.width(), grid.height()).into_bytes();
    for row in (0..grid.height()).rev() {
        for col in 0..grid.width() {
            pgm.push(if grid.is_occupied((col as isize, row as isize)) {
                0
            } else {
                254
            });
        }
    }
    std::fs::write(dir.join(format!("{stem}.pgm")), pgm)?;
    let yaml = format!(
        "image: {stem}.pgm\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        grid.resolution(),
        grid.origin().x,
        grid.origin().y
    );
    let path = dir.join(format!("{stem}.yaml"));
    std::fs::write(&path, yaml)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn save_then_load_round_trips() {
        let dir = std::env::temp_dir().join(format!("navsim_map_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut g = Grid::new(30, 20, 0.05, Vector2::new(-1.5, 2.0));
        g.fill_box(-1.0, 2.2, 0.0, 2.5, true);
        g.set((29, 19), true);
        let path = save(&g, &dir, "room").unwrap();
        assert_eq!(load(&path).unwrap(), g);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn ascii_pgm_thresholds_and_negate() {
        // 3 x 1: black (occupied), mid grey (unknown -> occupied), white (free).
        let img = parse_pgm(b"P2\n# c\n3 1\n255\n0 128 254\n").unwrap();
        assert_eq!(img.pixels, vec![0, 128, 254]);
        let meta = parse_meta(
            "image: a.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\nnegate: 1\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
            Path::new("a.yaml"),
        )
        .unwrap();
        assert!(meta.negate);
        assert!(parse_meta("image: a.pgm\n", Path::new("a.yaml")).is_err());
        assert!(parse_pgm(b"P5\n4 4\n255\n\x00").is_err());
    }
}
