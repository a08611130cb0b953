//! Map exports for rescue tools: GeoJSON, KML, CSV and Cursor-on-Target.
