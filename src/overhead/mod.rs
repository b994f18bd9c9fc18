//! Georeferenced overhead imagery and the overhead-image factor: the georeference of a harbour,
//! the pixel grid of an overhead image and its GIS side files, the tiled structure map, the
//! candidate image carved at a keyframe, the registration seam and the aiding that turns a
//! registration into an absolute measurement of the keyframe.

pub mod aiding;
pub mod candidate;
mod georef;
mod grid;
pub mod map;
pub mod mask;
pub mod matcher;
pub mod network;
pub mod outlines;
pub mod registration;
pub mod relief;
pub mod tiles;

pub use aiding::{
    OverheadAiding, OverheadConfig, OverheadError, OverheadFactor, OverheadOutcome, OverheadQuery, OverheadSource,
    OverheadStats, OverheadWorker, RegistrationKind,
};
pub use georef::{Georeference, UtmCoordinate, utm_forward, utm_zone};
pub use grid::{ImageGrid, MaskClass, write_georeference_files};
pub use map::{MapConfig, MapError, OutlineSource};
pub use mask::OverheadMap;
pub use relief::ReliefDisplacement;
