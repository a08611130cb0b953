//! Terrain elevation from dropped markers and an elevation grid with uncertainty.
