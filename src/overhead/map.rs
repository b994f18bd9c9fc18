//! The overhead map: a georeferenced class mask of the harbour reduced to what does not move
//! (static structure) and, apart, the vessels the image saw, held in tiles so that a 400 Mpx
//! harbour costs memory only where there is something, and read row by row from its PNG so that
//! it is never held twice.
//!
//! Pixels map to NED metres from the map's georeference through one affine transform (the
//! world file's six terms, rotation included, turned from UTM into the local tangent plane).
#![warn(missing_docs)]

use super::georef::{Georeference, utm_zone};
use super::grid::{ImageGrid, MaskClass};
use super::mask::{MaskBuilder, OverheadMap, PixelTransform};
use super::outlines::{Rasterisation, rasterise_geojson};
use super::relief::ReliefDisplacement;
use serde::{Deserialize, Serialize};
use std::io::BufReader;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a map could not be loaded; each names the file.
#[derive(Debug, Error)]
pub enum MapError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The file was read but says something that cannot be used (a bad world file, a map
    /// file's field, a mask with no structure).
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, in words.
        message: String,
    },
    /// The image does not decode.
    #[error("{path}: not a readable PNG: {message}")]
    Png {
        /// The file.
        path: PathBuf,
        /// What the decoder said.
        message: String,
    },
}

fn invalid(path: &Path, message: impl Into<String>) -> MapError {
    MapError::Invalid { path: path.into(), message: message.into() }
}

/// The colours the mask is painted in (`#RRGGBB`); a pixel takes the class of the nearest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaskColours {
    /// Open water (default blue).
    pub water: String,
    /// Static structure: piers, quays, pilings (default white).
    pub structure: String,
    /// Vessels, which the map keeps apart because they move (default red).
    pub vessel: String,
}

impl Default for MaskColours {
    fn default() -> Self {
        Self { water: "#0000FF".into(), structure: "#FFFFFF".into(), vessel: "#FF0000".into() }
    }
}

fn parse_hex(s: &str) -> Option<[u8; 3]> {
    let h = s.strip_prefix('#')?;
    if h.len() != 6 {
        return None;
    }
    let v = u32::from_str_radix(h, 16).ok()?;
    Some([(v >> 16) as u8, (v >> 8) as u8, v as u8])
}

impl MaskColours {
    /// The palette in class order, or which key is not a colour.
    pub fn palette(&self) -> Result<[(MaskClass, [u8; 3]); 3], String> {
        let get = |k: &str, v: &str| parse_hex(v).ok_or_else(|| format!("colours.{k}: {v:?} is not #RRGGBB"));
        Ok([
            (MaskClass::Water, get("water", &self.water)?),
            (MaskClass::Structure, get("structure", &self.structure)?),
            (MaskClass::Vessel, get("vessel", &self.vessel)?),
        ])
    }
}

fn classify(palette: &[(MaskClass, [u8; 3]); 3], c: [u8; 3]) -> MaskClass {
    let d = |k: &[u8; 3]| k.iter().zip(c).map(|(a, b)| (*a as i32 - b as i32).pow(2)).sum::<i32>();
    palette.iter().min_by_key(|(_, k)| d(k)).map_or(MaskClass::Water, |(class, _)| *class)
}

/// The classes of one row of 8-bit pixels of `channels` samples (grey is painted as RGB grey).
fn classified<'a>(
    row: &'a [u8],
    channels: usize,
    palette: &'a [(MaskClass, [u8; 3]); 3],
) -> impl Iterator<Item = MaskClass> + 'a {
    row.chunks_exact(channels.max(1)).map(move |p| {
        let rgb = if channels < 3 { [p[0]; 3] } else { [p[0], p[1], p[2]] };
        classify(palette, rgb)
    })
}

fn with_structure(map: OverheadMap, path: &Path) -> Result<OverheadMap, MapError> {
    if map.class_counts[1] == 0 {
        return Err(invalid(path, "the mask has no structure pixels: nothing to register against"));
    }
    Ok(map)
}

pub(crate) fn is_tiff(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("tif") || e.eq_ignore_ascii_case("tiff"))
}

/// Size and georeference of a raster of either format.
pub(crate) fn raster_georeference(
    path: &Path,
    georef: &Georeference,
) -> Result<(usize, usize, PixelTransform), MapError> {
    if is_tiff(path) {
        let t = GeoTiff::open(path, georef)?;
        return Ok((t.width, t.height, t.transform));
    }
    let (w, h) =
        image::image_dimensions(path).map_err(|e| MapError::Png { path: path.into(), message: e.to_string() })?;
    Ok((w as usize, h as usize, read_world_file(path, georef)?))
}

/// A GeoTIFF opened for reading: its size, samples per pixel and georeference.
struct GeoTiff {
    path: PathBuf,
    decoder: tiff::decoder::Decoder<BufReader<std::fs::File>>,
    width: usize,
    height: usize,
    channels: usize,
    transform: PixelTransform,
}

impl GeoTiff {
    fn open(path: &Path, georef: &Georeference) -> Result<Self, MapError> {
        use tiff::ColorType;
        use tiff::tags::Tag;
        let bad = |e: tiff::TiffError| invalid(path, format!("not a readable TIFF: {e}"));
        let file = std::fs::File::open(path).map_err(|source| MapError::Io { path: path.into(), source })?;
        let mut d = tiff::decoder::Decoder::new(BufReader::new(file)).map_err(bad)?;
        let (w, h) = d.dimensions().map_err(bad)?;
        let channels = match d.colortype().map_err(bad)? {
            ColorType::Gray(8) => 1,
            ColorType::GrayA(8) => 2,
            ColorType::RGB(8) => 3,
            ColorType::RGBA(8) => 4,
            other => return Err(invalid(path, format!("{other:?} pixels: the mask must be 8-bit grey or RGB(A)"))),
        };
        if d.find_tag_unsigned::<u16>(Tag::PlanarConfiguration).map_err(bad)?.unwrap_or(1) != 1 {
            return Err(invalid(path, "planar (band-separated) TIFFs are not read; save the mask interleaved"));
        }
        let f64s = |d: &mut tiff::decoder::Decoder<_>, tag| -> Result<Option<Vec<f64>>, MapError> {
            d.find_tag(tag).map_err(bad)?.map(|v| v.into_f64_vec().map_err(bad)).transpose()
        };
        let keys =
            d.find_tag(Tag::GeoKeyDirectoryTag).map_err(bad)?.map(|v| v.into_u16_vec()).transpose().map_err(bad)?;
        let key = |id: u16| -> Option<u16> {
            let k = keys.as_ref()?;
            // Header of four, then (id, location, count, value) per key; location 0: the value is inline.
            k.get(4..)?.chunks_exact(4).find(|e| e[0] == id && e[1] == 0).map(|e| e[3])
        };
        // PixelIsArea (the default): the tie point is a pixel's corner, not its centre.
        let corner = key(1025).unwrap_or(1) == 1;
        let affine = if let Some(m) = f64s(&mut d, Tag::ModelTransformationTag)? {
            if m.len() != 16 {
                return Err(invalid(path, "ModelTransformation must hold 16 numbers"));
            }
            [m[0], m[4], m[1], m[5], m[3], m[7]]
        } else {
            let scale = f64s(&mut d, Tag::ModelPixelScaleTag)?;
            let tie = f64s(&mut d, Tag::ModelTiepointTag)?;
            let (Some(s), Some(t)) = (scale, tie) else {
                return Err(invalid(
                    path,
                    "no ModelTransformation nor ModelPixelScale + ModelTiepoint: not georeferenced",
                ));
            };
            if s.len() < 2 || t.len() < 6 {
                return Err(invalid(path, "ModelPixelScale or ModelTiepoint is too short"));
            }
            [s[0], 0.0, 0.0, -s[1], t[3] - t[0] * s[0], t[4] + t[1] * s[1]]
        };
        // Move the origin from the corner to the centre of pixel (0, 0), as a world file has it.
        let half = if corner { 0.5 } else { 0.0 };
        let a = [
            affine[0],
            affine[1],
            affine[2],
            affine[3],
            affine[4] + half * (affine[0] + affine[2]),
            affine[5] + half * (affine[1] + affine[3]),
        ];
        if a.iter().any(|x| !x.is_finite()) {
            return Err(invalid(path, "its georeference holds a value that is not a number"));
        }
        let transform = match (key(1024), key(3072)) {
            (Some(2), _) => PixelTransform::from_geographic_affine(a, georef),
            (_, Some(code @ 32601..=32660)) => PixelTransform::from_utm_affine(a, (code - 32600) as u8, true, georef),
            (_, Some(code @ 32701..=32760)) => PixelTransform::from_utm_affine(a, (code - 32700) as u8, false, georef),
            (_, Some(code)) => return Err(invalid(path, format!("EPSG {code}: only WGS 84 UTM or degrees is read"))),
            (_, None) => {
                PixelTransform::from_utm_affine(a, utm_zone(georef.longitude_deg), georef.latitude_deg >= 0.0, georef)
            }
        }
        .map_err(|m| invalid(path, m))?;
        Ok(Self { path: path.into(), decoder: d, width: w as usize, height: h as usize, channels, transform })
    }

    /// Calls `f` with each row of pixels, top to bottom, holding one strip or row of tiles.
    fn for_each_row(&mut self, mut f: impl FnMut(&[u8])) -> Result<(), MapError> {
        let path = self.path.clone();
        let bad = |e: tiff::TiffError| invalid(&path, format!("not a readable TIFF: {e}"));
        let (w, h, ch) = (self.width, self.height, self.channels);
        let d = &mut self.decoder;
        let (cw, chh) = d.chunk_dimensions();
        let (cw, chh) = (cw.max(1) as usize, chh.max(1) as usize);
        let across = w.div_ceil(cw);
        let chunks = match d.get_chunk_type() {
            tiff::decoder::ChunkType::Strip => d.strip_count().map_err(bad)? as usize,
            tiff::decoder::ChunkType::Tile => d.tile_count().map_err(bad)? as usize,
        };
        if chunks < h.div_ceil(chh) * across {
            return Err(invalid(&path, "holds fewer strips or tiles than its size needs"));
        }
        let mut band = vec![0u8; chh * w * ch];
        for band_index in 0..h.div_ceil(chh) {
            let rows = chh.min(h - band_index * chh);
            for tx in 0..across {
                let index = band_index * across + tx;
                let data = match d.read_chunk(index as u32).map_err(bad)? {
                    tiff::decoder::DecodingResult::U8(v) => v,
                    _ => return Err(invalid(&path, "a chunk is not 8-bit")),
                };
                let cols = cw.min(w - tx * cw);
                let stride = data.len() / rows.max(1);
                if stride < cols * ch {
                    return Err(invalid(&path, format!("chunk {index} holds too few bytes")));
                }
                for r in 0..rows {
                    let src = &data[r * stride..r * stride + cols * ch];
                    band[(r * w + tx * cw) * ch..(r * w + tx * cw + cols) * ch].copy_from_slice(src);
                }
            }
            for r in 0..rows {
                f(&band[r * w * ch..(r + 1) * w * ch]);
            }
        }
        Ok(())
    }
}

/// The UTM zone a `.prj` names (`UTM zone 18N`, or EPSG 326zz / 327zz).
fn zone_of_prj(wkt: &str) -> Option<(u8, bool)> {
    if let Some(i) = wkt.find("UTM zone ") {
        let rest = &wkt[i + 9..];
        let digits: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
        let zone: u8 = digits.parse().ok()?;
        let hemi = rest[digits.len()..].chars().next()?;
        return (1..=60).contains(&zone).then_some((zone, hemi != 'S'));
    }
    let i = wkt.rfind("\"EPSG\",\"")?;
    let code: u32 = wkt[i + 8..].chars().take_while(|c| c.is_ascii_digit()).collect::<String>().parse().ok()?;
    match code {
        32601..=32660 => Some(((code - 32600) as u8, true)),
        32701..=32760 => Some(((code - 32700) as u8, false)),
        _ => None,
    }
}

impl OverheadMap {
    /// From an in-memory class mask image (the simulator's), north-up on `grid`.
    pub fn from_mask_image(mask: &image::RgbImage, grid: &ImageGrid, georef: Georeference) -> Self {
        let palette = MaskColours::default().palette().expect("default colours parse");
        let mut b =
            MaskBuilder::new(georef, PixelTransform::north_up(grid), mask.width() as usize, mask.height() as usize);
        for row in mask.rows() {
            b.push_row(row.map(|p| classify(&palette, p.0)));
        }
        b.finish()
    }

    /// Reads a class-mask PNG and its world file (`.pgw` beside it; its `.prj` names the UTM
    /// zone, otherwise the georeference's zone), a row at a time.
    pub fn load_png(path: &Path, georef: Georeference, colours: &MaskColours) -> Result<Self, MapError> {
        let palette = colours.palette().map_err(|m| invalid(path, m))?;
        let transform = read_world_file(path, &georef)?;
        let png_err = |e: png::DecodingError| MapError::Png { path: path.into(), message: e.to_string() };
        let file = std::fs::File::open(path).map_err(|source| MapError::Io { path: path.into(), source })?;
        let mut decoder = png::Decoder::new(BufReader::new(file));
        decoder.set_transformations(png::Transformations::normalize_to_color8());
        let mut reader = decoder.read_info().map_err(png_err)?;
        let (w, h) = (reader.info().width as usize, reader.info().height as usize);
        if reader.info().interlaced {
            return Err(invalid(path, "interlaced PNGs cannot be read row by row; save the mask without interlacing"));
        }
        let channels = match reader.output_color_type().0 {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => return Err(invalid(path, "palette PNG was not expanded")),
        };
        let mut b = MaskBuilder::new(georef, transform, w, h);
        while let Some(row) = reader.next_row().map_err(png_err)? {
            b.push_row(classified(row.data(), channels, &palette));
        }
        with_structure(b.finish(), path)
    }

    /// Reads a class-mask GeoTIFF (8-bit grey, grey + alpha, RGB or RGBA, in strips or tiles;
    /// uncompressed, LZW or Deflate), georeferenced by its ModelTransformation or its
    /// ModelPixelScale and ModelTiepoint tags in UTM (ProjectedCSType EPSG 326zz / 327zz) or
    /// WGS84 degrees, a strip or a row of tiles at a time.
    pub fn load_geotiff(path: &Path, georef: Georeference, colours: &MaskColours) -> Result<Self, MapError> {
        let palette = colours.palette().map_err(|m| invalid(path, m))?;
        let mut tif = GeoTiff::open(path, &georef)?;
        let (w, h) = (tif.width, tif.height);
        let mut b = MaskBuilder::new(georef, tif.transform, w, h);
        let channels = tif.channels;
        tif.for_each_row(|row| b.push_row(classified(row, channels, &palette)))?;
        with_structure(b.finish(), path)
    }

    /// A mask of either format, by its extension (`.tif`/`.tiff`: GeoTIFF, otherwise PNG).
    pub fn load(path: &Path, georef: Georeference, colours: &MaskColours) -> Result<Self, MapError> {
        if is_tiff(path) { Self::load_geotiff(path, georef, colours) } else { Self::load_png(path, georef, colours) }
    }
}

fn read_world_file(png: &Path, georef: &Georeference) -> Result<PixelTransform, MapError> {
    let candidates = ["pgw", "pngw", "wld"].map(|e| png.with_extension(e));
    let Some(pgw) = candidates.iter().find(|p| p.exists()) else {
        return Err(invalid(png, "no world file beside it (.pgw, .pngw or .wld): the image is not georeferenced"));
    };
    let text = std::fs::read_to_string(pgw).map_err(|source| MapError::Io { path: pgw.clone(), source })?;
    let prj = png.with_extension("prj");
    let (zone, north) = match std::fs::read_to_string(&prj) {
        Ok(wkt) => zone_of_prj(&wkt).ok_or_else(|| invalid(&prj, "names no UTM zone (only UTM/WGS 84 is read)"))?,
        Err(_) => (utm_zone(georef.longitude_deg), georef.latitude_deg >= 0.0),
    };
    PixelTransform::from_world_file(&text, zone, north, georef).map_err(|m| invalid(pgw, m))
}

/// Where the map and the dive's initial fix are: the standalone map file of `oislam slam --map`
/// and the `[map]` section of the companion configuration. Paths are relative to the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapConfig {
    /// The map's origin and projection (`[georef]`): the NED frame everything is in.
    pub georef: Georeference,
    /// The georeferenced overhead image (PNG with a world file, or a GeoTIFF), for pictures and
    /// the network.
    #[serde(default)]
    pub overhead_image: Option<String>,
    /// Its class mask (PNG with a world file, or a GeoTIFF `.tif`): what registration uses.
    #[serde(default)]
    pub overhead_mask: Option<String>,
    /// Or the structures as vector outlines, rasterised into the mask (`[outlines]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outlines: Option<OutlineSource>,
    /// The mask's class colours (`[colours]`).
    #[serde(default)]
    pub colours: MaskColours,
    /// How the image was taken, to remove relief displacement from its mask (`[relief]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relief: Option<ReliefDisplacement>,
    /// Where the dive starts, NED metres from the georeference, and the heading in degrees. Leave
    /// the position out where it is not known: the sonar localises in the map first. Leave the
    /// heading out to take the compass's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_north_m: Option<f64>,
    /// East of the start, metres from the georeference (with `initial_north_m`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_east_m: Option<f64>,
    /// Heading at the start, degrees clockwise from true north; none: the compass's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_heading_deg: Option<f64>,
    /// How well the initial fix is known (1 sigma): any size; beyond
    /// `[slam.localisation] trust_fix_*` the sonar localises within it first.
    #[serde(default = "one")]
    pub initial_sigma_m: f64,
    /// How well the initial heading is known (1 sigma), degrees.
    #[serde(default = "one")]
    pub initial_sigma_deg: f64,
}

fn one() -> f64 {
    1.0
}

fn tenth() -> f64 {
    0.1
}

/// Piers, quays, breakwaters and pilings as GeoJSON in WGS84 (an OpenStreetMap export).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutlineSource {
    /// The GeoJSON file.
    pub file: String,
    /// Metres per pixel of the rasterised mask.
    #[serde(default = "tenth")]
    pub resolution_m: f64,
    /// Width given to outlines that are lines (quay walls) or points (pilings), metres.
    #[serde(default = "one")]
    pub width_m: f64,
}

/// Water kept around rasterised outlines: a sonar range beyond the outermost structure.
const OUTLINE_MARGIN_M: f64 = 40.0;

impl MapConfig {
    /// A standalone map file; its paths are made relative to the working directory.
    pub fn load(path: &Path) -> Result<Self, MapError> {
        let text = std::fs::read_to_string(path).map_err(|source| MapError::Io { path: path.into(), source })?;
        let mut c: MapConfig = toml::from_str(&text).map_err(|e| invalid(path, e.to_string()))?;
        c.resolve_paths(path.parent().unwrap_or(Path::new(".")));
        let problems = c.problems();
        if !problems.is_empty() {
            return Err(invalid(path, problems.join("; ")));
        }
        Ok(c)
    }

    /// Makes the relative paths of the image, the mask and the outlines relative to `base`
    /// (the directory of the file they were written in).
    pub fn resolve_paths(&mut self, base: &Path) {
        let outlines = self.outlines.as_mut().map(|o| &mut o.file);
        for p in [self.overhead_image.as_mut(), self.overhead_mask.as_mut(), outlines].into_iter().flatten() {
            if Path::new(p.as_str()).is_relative() {
                *p = base.join(&*p).display().to_string();
            }
        }
    }

    /// Every impossible value, naming its key.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if !self.georef.is_valid() {
            p.push("georef: latitude must be within +-84 deg, longitude within +-180".into());
        }
        for (k, v) in [
            ("initial_north_m", self.initial_north_m),
            ("initial_east_m", self.initial_east_m),
            ("initial_heading_deg", self.initial_heading_deg),
        ] {
            if let Some(v) = v.filter(|v| !v.is_finite()) {
                p.push(format!("{k}: {v} is not a number"));
            }
        }
        if self.initial_north_m.is_some() != self.initial_east_m.is_some() {
            p.push("initial_north_m and initial_east_m: give both, or neither where the start is not known".into());
        }
        for (k, v) in [("initial_sigma_m", self.initial_sigma_m), ("initial_sigma_deg", self.initial_sigma_deg)] {
            if !(v.is_finite() && v > 0.0) {
                p.push(format!("{k}: {v} must be a positive number"));
            }
        }
        if let Err(m) = self.colours.palette() {
            p.push(m);
        }
        if self.overhead_mask.is_some() && self.outlines.is_some() {
            p.push("overhead_mask and outlines: give one source of the mask, not both".into());
        }
        if let Some(r) = &self.relief {
            p.extend(r.problems());
            if self.outlines.is_some() {
                p.push("relief and outlines: outlines are footprints, relief is removed from an image's mask".into());
            }
        }
        if let Some(o) = &self.outlines {
            for (k, v) in [("outlines.resolution_m", o.resolution_m), ("outlines.width_m", o.width_m)] {
                if !(v.is_finite() && v > 0.0) {
                    p.push(format!("{k}: {v} must be a positive number"));
                }
            }
        }
        p
    }

    /// The dive's start as the first keyframe's prior.
    pub fn initial_fix(&self) -> crate::slam::global::InitialFix {
        let position = self.initial_north_m.zip(self.initial_east_m).map(|(n, e)| crate::geometry::Point2::new(n, e));
        crate::slam::global::InitialFix {
            position,
            heading_rad: self.initial_heading_deg.map(f64::to_radians),
            sigmas: [self.initial_sigma_m, self.initial_sigma_m, self.initial_sigma_deg.to_radians()],
        }
    }

    /// The structure mask, checked against the overhead image when both are given, or
    /// rasterised from the outlines.
    pub fn load_mask(&self) -> Result<Option<OverheadMap>, MapError> {
        if let Some(o) = &self.outlines {
            let path = Path::new(&o.file);
            let text = std::fs::read_to_string(path).map_err(|source| MapError::Io { path: path.into(), source })?;
            let r = Rasterisation { resolution_m: o.resolution_m, line_width_m: o.width_m, margin_m: OUTLINE_MARGIN_M };
            return rasterise_geojson(&text, self.georef, r).map(Some).map_err(|e| invalid(path, e.to_string()));
        }
        let Some(mask) = &self.overhead_mask else { return Ok(None) };
        let mask_path = Path::new(mask);
        let map = OverheadMap::load(mask_path, self.georef, &self.colours)?;
        let map = match &self.relief {
            Some(r) => r.remove_from(&map),
            None => map,
        };
        if let Some(img) = &self.overhead_image {
            let img_path = Path::new(img);
            let (w, h, image_transform) = raster_georeference(img_path, &self.georef)?;
            if (w, h) != (map.width, map.height) {
                return Err(invalid(
                    mask_path,
                    format!("is {}x{} pixels but its image {} is {w}x{h}", map.width, map.height, img_path.display()),
                ));
            }
            let off = image_transform.origin.distance(map.transform.origin);
            let steps = (image_transform.column_step - map.transform.column_step).norm()
                + (image_transform.row_step - map.transform.row_step).norm();
            if off > 0.5 * map.transform.resolution() || steps > 1e-3 * map.transform.resolution() {
                return Err(invalid(
                    mask_path,
                    format!(
                        "its georeference disagrees with its image {} (origins {off:.2} m apart)",
                        img_path.display()
                    ),
                ));
            }
        }
        Ok(Some(map))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point2;
    use crate::overhead::write_georeference_files;

    fn georef() -> Georeference {
        Georeference { latitude_deg: 40.746, longitude_deg: -74.0255, x_axis_heading_deg: 75.0 }
    }

    #[test]
    fn world_file_round_trip_puts_pixels_where_they_were() {
        let grid = ImageGrid::covering(Point2::new(-60.0, -80.0), Point2::new(140.0, 190.0), 0.1);
        let dir = std::env::temp_dir().join(format!("oislam-map-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("m.png");
        write_georeference_files(&png, &grid, &georef()).unwrap();
        let t = read_world_file(&png, &georef()).unwrap();
        for (c, r) in [(0.0, 0.0), (1234.0, 987.0), (2699.0, 1999.0)] {
            let d = t.pixel_to_ned(c, r).distance(grid.pixel_center(c, r));
            assert!(d < 0.01, "pixel {c},{r} is {d} m off");
            let (cc, rr) = t.ned_to_pixel(grid.pixel_center(c, r));
            assert!((cc - c).abs() < 0.1 && (rr - r).abs() < 0.1);
        }
        assert!(t.rotation_deg().abs() < 1.0, "north-up: {}", t.rotation_deg());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn tiles_hold_only_structure_and_lookups_find_it() {
        let grid = ImageGrid::covering(Point2::new(0.0, 0.0), Point2::new(100.0, 100.0), 0.1);
        let mut mask = image::RgbImage::from_pixel(grid.width, grid.height, image::Rgb([0, 0, 255]));
        for y in 100..120 {
            for x in 300..900 {
                mask.put_pixel(x, y, image::Rgb([250, 250, 250]));
            }
        }
        let map = OverheadMap::from_mask_image(&mask, &grid, georef());
        assert_eq!(map.class_counts[1], 20 * 600);
        let (stored, all) = map.stored_tiles();
        assert!(stored <= 4 && all == 16, "{stored} of {all}");
        assert!(map.structure_at(grid.pixel_center(500.0, 110.0)));
        assert!(!map.structure_at(grid.pixel_center(500.0, 130.0)));
        assert!(!map.structure_at(Point2::new(-50.0, 0.0)));
        let moved = map.moved(Point2::new(0.0, 10.0), 0.0, Point2::default());
        assert!(moved.structure_at(grid.pixel_center(500.0, 110.0) + Point2::new(0.0, 10.0)));
    }

    /// Writes `mask` as an RGB GeoTIFF with the world-file terms `v` (UTM of the georeference's
    /// zone): by pixel scale and tie point (PixelIsArea; `v` must be grid-aligned), or by a
    /// ModelTransformation (PixelIsPoint).
    fn write_geotiff(path: &Path, mask: &image::RgbImage, v: &[f64; 6], by_matrix: bool) {
        use tiff::encoder::{TiffEncoder, colortype::RGB8};
        use tiff::tags::Tag;
        let zone = utm_zone(georef().longitude_deg) as u16;
        let raster_type = if by_matrix { 2 } else { 1 };
        let keys: [u16; 16] = [1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, raster_type, 3072, 0, 1, 32600 + zone];
        let mut enc = TiffEncoder::new(std::fs::File::create(path).unwrap()).unwrap();
        let mut img = enc.new_image::<RGB8>(mask.width(), mask.height()).unwrap();
        if by_matrix {
            let m = [v[0], v[2], 0.0, v[4], v[1], v[3], 0.0, v[5], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
            img.encoder().write_tag(Tag::ModelTransformationTag, &m[..]).unwrap();
        } else {
            // The tie point is pixel (0, 0)'s corner, half a pixel from the world file's centre.
            let (cx, cy) = (v[4] - 0.5 * v[0], v[5] - 0.5 * v[3]);
            img.encoder().write_tag(Tag::ModelPixelScaleTag, &[v[0], -v[3], 0.0][..]).unwrap();
            img.encoder().write_tag(Tag::ModelTiepointTag, &[0.0, 0.0, 0.0, cx, cy, 0.0][..]).unwrap();
        }
        img.encoder().write_tag(Tag::GeoKeyDirectoryTag, &keys[..]).unwrap();
        img.rows_per_strip(7).unwrap();
        img.write_data(mask.as_raw()).unwrap();
    }

    #[test]
    fn a_geotiff_mask_reads_as_its_png_twin() {
        let grid = ImageGrid::covering(Point2::new(-20.0, -30.0), Point2::new(40.0, 50.0), 0.1);
        let mut mask = image::RgbImage::from_pixel(grid.width, grid.height, image::Rgb([0, 0, 255]));
        for y in 100..160 {
            for x in 200..650 {
                mask.put_pixel(x, y, image::Rgb([255, 255, 255]));
            }
        }
        mask.put_pixel(3, 5, image::Rgb([255, 255, 255]));
        let dir = std::env::temp_dir().join(format!("oislam-geotiff-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("m.png");
        mask.save(&png).unwrap();
        write_georeference_files(&png, &grid, &georef()).unwrap();
        let text = std::fs::read_to_string(png.with_extension("pgw")).unwrap();
        let w: Vec<f64> = text.split_whitespace().map(|t| t.parse().unwrap()).collect();
        // The image as written (turned with the harbour frame), and the same grid-aligned.
        for (v, by_matrix) in [([w[0], w[1], w[2], w[3], w[4], w[5]], true), ([0.1, 0.0, 0.0, -0.1, w[4], w[5]], false)]
        {
            let twin_png = dir.join(format!("twin-{by_matrix}.png"));
            mask.save(&twin_png).unwrap();
            let terms: Vec<String> = v.iter().map(|x| format!("{x:.10}")).collect();
            std::fs::write(twin_png.with_extension("pgw"), terms.join("\n")).unwrap();
            let twin = OverheadMap::load_png(&twin_png, georef(), &MaskColours::default()).unwrap();
            let tif = dir.join(format!("m-{by_matrix}.tif"));
            write_geotiff(&tif, &mask, &v, by_matrix);
            let map = OverheadMap::load(&tif, georef(), &MaskColours::default()).unwrap();
            assert_eq!((map.width, map.height), (twin.width, twin.height));
            assert_eq!(map.class_counts, twin.class_counts);
            assert!(map.transform.origin.distance(twin.transform.origin) < 1e-6, "{:?}", map.transform);
            assert!((map.transform.column_step - twin.transform.column_step).norm() < 1e-9);
            assert!((map.transform.row_step - twin.transform.row_step).norm() < 1e-9);
            for (c, r) in [(3.0, 5.0), (200.0, 100.0), (649.0, 159.0), (650.0, 159.0), (2.0, 5.0)] {
                let p = twin.transform.pixel_to_ned(c, r);
                assert_eq!(map.structure_at(p), twin.structure_at(p), "pixel {c},{r}");
            }
            assert!(map.structure_at(twin.transform.pixel_to_ned(3.0, 5.0)));
        }
        // Without georeference tags: a clear error naming the file.
        let plain = dir.join("plain.tif");
        let mut enc = tiff::encoder::TiffEncoder::new(std::fs::File::create(&plain).unwrap()).unwrap();
        enc.write_image::<tiff::encoder::colortype::RGB8>(mask.width(), mask.height(), mask.as_raw()).unwrap();
        let e = OverheadMap::load(&plain, georef(), &MaskColours::default()).unwrap_err().to_string();
        assert!(e.contains("plain.tif") && e.contains("not georeferenced"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn prj_zones() {
        assert_eq!(zone_of_prj("PROJCS[\"WGS 84 / UTM zone 18N\",..."), Some((18, true)));
        assert_eq!(zone_of_prj("PROJCS[\"x\",AUTHORITY[\"EPSG\",\"32733\"]]"), Some((33, false)));
        assert_eq!(zone_of_prj("GEOGCS[\"WGS 84\"]"), None);
    }
}
