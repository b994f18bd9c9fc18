//! Georeferenced overhead imagery: the georeference of a harbour, the pixel grid of an overhead
//! image, and the GIS side files that place it (`.pgw` world file, `.prj`).

mod georef;
mod grid;

pub use georef::{Georeference, UtmCoordinate, utm_forward, utm_zone};
pub use grid::{ImageGrid, MaskClass, write_georeference_files};
