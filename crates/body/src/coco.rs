//! COCO person-keypoint annotations, parsed from a JSON string (the caller reads the file).

use std::collections::BTreeSet;

use serde::Deserialize;

use crate::{BodyError, Skeleton};

/// One person annotation.
#[derive(Clone, Debug, PartialEq)]
pub struct Annotation {
    /// COCO annotation id.
    pub id: u64,
    /// COCO image id.
    pub image_id: u64,
    /// Box `[x, y, width, height]` in pixels.
    pub bbox: [f64; 4],
    /// Labelled keypoints (v > 0) as observed, others missing.
    pub skeleton: Skeleton,
}

#[derive(Deserialize)]
struct CocoFile {
    annotations: Vec<CocoAnn>,
}

#[derive(Deserialize)]
struct CocoAnn {
    id: u64,
    #[serde(default)]
    image_id: u64,
    #[serde(default)]
    keypoints: Vec<f64>,
    #[serde(default)]
    bbox: Vec<f64>,
}

/// Parses the `annotations` of a COCO keypoints file; annotations without keypoints are skipped,
/// repeated ids are kept once.
pub fn parse_annotations(json: &str) -> Result<Vec<Annotation>, BodyError> {
    let file: CocoFile = serde_json::from_str(json).map_err(|e| BodyError::Json(e.to_string()))?;
    let mut seen = BTreeSet::new();
    let mut out = Vec::new();
    for a in file.annotations {
        if a.keypoints.is_empty() || !seen.insert(a.id) {
            continue;
        }
        let skeleton = Skeleton::from_coco(a.id, &a.keypoints)?;
        let bbox = match a.bbox.as_slice() {
            [x, y, w, h] => [*x, *y, *w, *h],
            _ => [f64::NAN; 4],
        };
        out.push(Annotation {
            id: a.id,
            image_id: a.image_id,
            bbox,
            skeleton,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_deduplicates() {
        let mut kp = vec![0.0; 51];
        kp[15] = 5.0;
        kp[16] = 6.0;
        kp[17] = 1.0;
        let ann = serde_json::json!({"id": 7, "image_id": 3, "keypoints": kp, "bbox": [1, 2, 3, 4], "segmentation": [[1, 2]]});
        let js = serde_json::json!({"images": [], "annotations": [ann.clone(), ann]}).to_string();
        let a = parse_annotations(&js).unwrap();
        assert_eq!(a.len(), 1);
        assert_eq!(a[0].bbox, [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(a[0].skeleton.located_count(), 1);
        assert!(a[0].skeleton.get(crate::Joint::LeftShoulder).is_some());
        assert!(parse_annotations("{\"annotations\": 3}").is_err());
        let bad =
            serde_json::json!({"annotations": [{"id": 1, "keypoints": [1.0, 2.0]}]}).to_string();
        assert!(matches!(
            parse_annotations(&bad),
            Err(BodyError::KeypointArrayLength { id: 1, len: 2 })
        ));
    }
}
