//! The localization stage on the pipeline's state: the reference point of a detection (box,
//! keypoints, posture class), its pinhole depth, and the geometric estimate (homography or ray
//! cast) fused with the size-based range. The pure geometry is in [`crate::localize`].

use super::*;

impl Fusion {
    pub(crate) fn person(&self, d: &Detection) -> Option<PersonInfo> {
        let kps = d.keypoints.as_ref()?;
        if kps.len() != sarmap_protocol::COCO_KEYPOINTS {
            return None;
        }
        let mut arr = [[f64::NAN, f64::NAN, 0.0]; sarmap_body::NUM_JOINTS];
        for (a, k) in arr.iter_mut().zip(kps) {
            if let Some(k) = k {
                *a = [k.0, k.1, k.2];
            }
        }
        let s = Skeleton::from_detections(&arr, self.cfg.keypoint_min_conf);
        if s.observed_count() < 3 {
            return None;
        }
        let skeleton = self.completer.complete(&s);
        let b = d.bbox;
        let estimate =
            sarmap_body::classify(&skeleton, Some([b.x_min, b.y_min, b.width(), b.height()]));
        Some(PersonInfo { skeleton, estimate })
    }

    pub(crate) fn reference(
        &self,
        d: &Detection,
        class: &ClassConfig,
        person: Option<&PersonInfo>,
    ) -> Reference {
        let b = d.bbox;
        let (cx, cy) = b.center();
        let (bx, by) = b.bottom_center();
        match class.reference_height {
            ReferenceHeight::Feet => Reference {
                px: Point2::new(bx, by),
                tangent_sphere_r: 0.0,
                raised_m: 0.0,
                raised_sigma_m: 0.0,
                label: "bottom",
            },
            ReferenceHeight::Centre => Reference {
                px: Point2::new(cx, cy),
                tangent_sphere_r: 0.0,
                raised_m: 0.0,
                raised_sigma_m: 0.0,
                label: "centre",
            },
            ReferenceHeight::CentreAboveGround(r) => match self.cfg.raised_point {
                RaisedPoint::CentreCorrected => Reference {
                    px: Point2::new(cx, cy),
                    tangent_sphere_r: 0.0,
                    raised_m: r,
                    raised_sigma_m: 0.0,
                    label: "centre_raised",
                },
                RaisedPoint::CentreUncorrected => Reference {
                    px: Point2::new(cx, cy),
                    tangent_sphere_r: 0.0,
                    raised_m: 0.0,
                    raised_sigma_m: 0.0,
                    label: "centre",
                },
                RaisedPoint::Bottom => Reference {
                    px: Point2::new(bx, by),
                    tangent_sphere_r: 0.0,
                    raised_m: 0.0,
                    raised_sigma_m: 0.0,
                    label: "bottom",
                },
            },
            ReferenceHeight::Person => {
                use sarmap_body::Joint;
                let lying =
                    person.is_some_and(|p| p.estimate.class == sarmap_body::PostureClass::Lying);
                if lying {
                    if let Some((x, y)) =
                        person.and_then(|p| p.skeleton.midpoint(Joint::LeftHip, Joint::RightHip))
                    {
                        return Reference {
                            px: Point2::new(x, y),
                            tangent_sphere_r: 0.0,
                            raised_m: LYING_CENTRE_HEIGHT_M,
                            raised_sigma_m: 0.03,
                            label: "hips",
                        };
                    }
                    return Reference {
                        px: Point2::new(cx, cy),
                        tangent_sphere_r: 0.0,
                        raised_m: LYING_CENTRE_HEIGHT_M,
                        raised_sigma_m: 0.03,
                        label: "centre_raised",
                    };
                }
                let height = self.cfg.body_sizes.height_m;
                if let Some(p) = person {
                    let obs = |j: Joint| {
                        p.skeleton
                            .is_observed(j)
                            .then(|| p.skeleton.get(j))
                            .flatten()
                            .map(|k| (k.x, k.y))
                    };
                    let ankles = match (obs(Joint::LeftAnkle), obs(Joint::RightAnkle)) {
                        (Some(a), Some(b)) => Some(((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0)),
                        (a, b) => a.or(b),
                    };
                    if let Some((x, y)) = ankles {
                        return Reference {
                            px: Point2::new(x, y),
                            tangent_sphere_r: 0.0,
                            raised_m: ANKLE_HEIGHT_FRACTION * height,
                            raised_sigma_m: 0.01,
                            label: "ankles",
                        };
                    }
                    // Legs hidden: completed ankles (and the box bottom) are guesses; the hip
                    // joints sit at a known fraction of stature above the feet.
                    if let (Some(a), Some(b)) = (obs(Joint::LeftHip), obs(Joint::RightHip))
                        && p.estimate.class == sarmap_body::PostureClass::Standing
                    {
                        return Reference {
                            px: Point2::new((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0),
                            tangent_sphere_r: 0.0,
                            raised_m: HIP_HEIGHT_FRACTION * height,
                            raised_sigma_m: HIP_HEIGHT_FRACTION
                                * height
                                * self.cfg.body_sizes.height_rel_sigma,
                            label: "hips_raised",
                        };
                    }
                }
                Reference {
                    px: Point2::new(bx, by),
                    tangent_sphere_r: 0.0,
                    raised_m: 0.0,
                    raised_sigma_m: 0.0,
                    label: "bottom",
                }
            }
        }
    }

    /// Pinhole depth (optical axis) of a detection and its sigma, from the class size or the
    /// person's body proportions.
    pub(crate) fn pinhole_depth(
        &self,
        d: &Detection,
        class: &ClassConfig,
        cam: &PinholeCamera,
        person: Option<&PersonInfo>,
        noise: &DetectionNoise,
    ) -> Option<(f64, f64, Point2<f64>)> {
        let b = d.bbox;
        let (cx, cy) = b.center();
        if class.reference_height == ReferenceHeight::Person {
            let p = person?;
            use sarmap_body::Joint;
            // Completed legs are guesses (a body cut by rubble completes to short legs): with no
            // ankle observed, measure on observed points only, and fall back to the torso
            // measures the body crate uses for sitting persons (shoulder width / upper arm).
            let legs_seen = p.skeleton.is_observed(Joint::LeftAnkle)
                || p.skeleton.is_observed(Joint::RightAnkle);
            // The body crate wants ideal pixels.
            let mut ideal = Skeleton::empty();
            for j in Joint::ALL {
                if let Some(k) = p.skeleton.get(j) {
                    let u = cam.undistort_pixel(&Point2::new(k.x, k.y)).ok()?;
                    let kp = sarmap_body::Keypoint::new(u.x, u.y, k.conf);
                    if p.skeleton.is_observed(j) {
                        ideal.set_observed(j, kp).ok()?;
                    } else if legs_seen {
                        ideal.set_completed(j, u.x, u.y, k.conf).ok()?;
                    }
                }
            }
            let sizes = &self.cfg.body_sizes;
            let est =
                sarmap_body::distance(&ideal, &p.estimate, cam.focal_px(), sizes).or_else(|_| {
                    let torso = sarmap_body::PostureEstimate {
                        class: sarmap_body::PostureClass::Sitting,
                        ..p.estimate
                    };
                    sarmap_body::distance(&ideal, &torso, cam.focal_px(), sizes)
                });
            let est = est.ok()?;
            let centre = p
                .skeleton
                .midpoint(sarmap_body::Joint::LeftHip, sarmap_body::Joint::RightHip)
                .map_or(Point2::new(cx, cy), |(x, y)| Point2::new(x, y));
            return Some((est.distance_m, est.sigma_m, centre));
        }
        if class.shape == ObjectShape::Sphere {
            let sides = [
                (Point2::new(b.x_min, cy), Point2::new(b.x_max, cy)),
                (Point2::new(cx, b.y_min), Point2::new(cx, b.y_max)),
            ];
            let (range, theta) = localize::sphere_range(cam, class.size_m, sides)?;
            let ray = cam.pixel_to_ray(&Point2::new(cx, cy)).ok()?;
            // Mean of two sides, each with its own box noise.
            let side_px = theta * cam.focal_px();
            let sigma_px = noise.pixel_sigma.hypot(noise.box_sigma_rel * side_px);
            let rel = class.size_sigma_rel.hypot(sigma_px / side_px);
            let depth = range * ray.z;
            return Some((depth, depth * rel, Point2::new(cx, cy)));
        }
        // Object: the larger box side in ideal pixels (undistort the side midpoints).
        let u = |x: f64, y: f64| cam.undistort_pixel(&Point2::new(x, y)).ok();
        let (l, r, t, bt) = (
            u(b.x_min, cy)?,
            u(b.x_max, cy)?,
            u(cx, b.y_min)?,
            u(cx, b.y_max)?,
        );
        let size = (r - l).norm().max((bt - t).norm());
        let depth = sarmap_geometry::pinhole_distance(class.size_m, cam.focal_px(), size).ok()?;
        let sigma_px =
            noise.pixel_sigma.hypot(noise.box_sigma_rel * size) * std::f64::consts::SQRT_2;
        let rel = class.size_sigma_rel.hypot(sigma_px / size);
        Some((depth, depth * rel, Point2::new(cx, cy)))
    }

    /// Homography estimate of the reference point; a raised point needs the camera centre.
    pub(crate) fn by_homography(
        &mut self,
        h: &Homography,
        cam: &CameraEntry,
        cam_to_world: Option<&Isometry3<f64>>,
        reference: &Reference,
        sigma_px: f64,
    ) -> Result<Estimate2, localize::Refusal> {
        if reference.raised_m > 0.0 {
            if let Some(c) = cam_to_world {
                return localize::by_homography_raised(
                    h,
                    &reference.px,
                    sigma_px,
                    &Point3::from(c.translation.vector),
                    &(c.rotation * nalgebra::Vector3::z()),
                    cam.ground_z,
                    reference.raised_m,
                    reference.raised_sigma_m,
                );
            }
            // No camera centre: the floor point, biased outward by r·d/h, is all there is.
            self.fail("raised_point_correction");
        }
        let mut e = localize::by_homography(h, &reference.px, sigma_px)?;
        if reference.tangent_sphere_r > 0.0
            && let Some(c) = cam_to_world
        {
            let foot = nalgebra::Vector2::new(c.translation.vector.x, c.translation.vector.y);
            let off = e.p - foot;
            let d = off.norm();
            let hc = c.translation.vector.z - cam.ground_z;
            if d > 1e-6 && hc > 0.0 {
                let alpha = hc.atan2(d);
                e.p += off / d * (reference.tangent_sphere_r * (1.0 - alpha.cos()) / alpha.sin());
            }
        }
        Ok(e)
    }

    /// Ray-cast estimate over the terrain map (flat prior elsewhere), and the ground height used.
    pub(crate) fn by_ray_cast(
        &self,
        f: &DetectionFrame,
        cam: &CameraEntry,
        pose: &Isometry3<f64>,
        cov: Option<&[f64; 36]>,
        reference: &Reference,
        sigma_px: f64,
    ) -> Result<(Estimate2, f64), localize::Refusal> {
        // Flat ground at the configured height, or at the ground the robot measured below it.
        let prior = self
            .ground_below(&f.robot, f.stamp_ns)
            .unwrap_or(self.grid.config().prior_z);
        // March the ray over the terrain map (where it has data; the flat prior elsewhere).
        // A point r above the ground meets terrain + r: march from an origin lowered by r.
        let mut z = prior;
        let mut zsig: f64 = 0.0;
        if self.counters.terrain_samples > 0 {
            let c2w = pose * cam.cam_to_body;
            if let Ok(ray) = cam.model.pixel_to_ray(&reference.px) {
                let dir = nalgebra::Unit::new_normalize(c2w.rotation * ray.into_inner());
                let origin = Point3::from(
                    c2w.translation.vector - nalgebra::Vector3::z() * reference.raised_m,
                );
                if let Ok(Some((_, hs))) = self.grid.intersect_ray(&origin, &dir, MAX_RAY_RANGE_M)
                    && hs.source == sarmap_terrain::HeightSource::Map
                {
                    z = hs.z;
                    zsig = hs.sigma;
                }
            }
        }
        localize::by_ray_cast(
            &cam.model,
            pose,
            &cam.cam_to_body,
            cov,
            &reference.px,
            sigma_px,
            z + reference.raised_m,
            zsig.hypot(reference.raised_sigma_m),
        )
        .map(|e| (e, z))
        .ok_or_else(|| {
            (
                "ray_misses_ground",
                format!(
                    "the ray through ({:.1}, {:.1}) meets no ground {:.2} m up ahead of the camera",
                    reference.px.x,
                    reference.px.y,
                    z + reference.raised_m
                ),
            )
        })
    }

    /// Places one detection on the ground: a geometric estimate (calibrated homography, or a ray
    /// cast from the robot pose) and, for robots that range by size, the pinhole range along the
    /// bearing, fused by information. Either alone is enough: a low camera whose reference
    /// plane is edge-on keeps the range estimate, a detection whose size is unusable keeps the
    /// geometric one. The refusal names why neither worked.
    pub(crate) fn localize(
        &mut self,
        f: &DetectionFrame,
        d: &Detection,
        class: &ClassConfig,
        cam: &CameraEntry,
        kind: RobotKind,
        body: Option<&(Isometry3<f64>, Option<[f64; 36]>)>,
    ) -> Result<Localized, localize::Refusal> {
        let person = if class.reference_height == ReferenceHeight::Person {
            self.person(d)
        } else {
            None
        };
        let mut reference = self.reference(d, class, person.as_ref());
        let b = d.bbox;
        let noise = self
            .robots
            .get(&f.robot)
            .map_or(self.cfg.default_noise(), |r| r.noise);
        let sigma_px = noise
            .pixel_sigma
            .hypot(noise.box_sigma_rel * (b.width() * b.height()).sqrt());
        // Camera pose: the robot's pose when known, else the homography's own.
        let cam_to_world = cam.world_pose(body.map(|(p, _)| p));
        if reference.label == "centre_raised"
            && class.shape == ObjectShape::Sphere
            && let Some(c2w) = &cam_to_world
        {
            // A camera less than twice the sphere's centre height sees that centre nearly edge-on
            // to its plane (0.10 m camera, 0.105 m ball: |h − r| = 5 mm, so a pixel moves it
            // metres); the box bottom grazes the sphere and meets the floor next to the contact
            // point, conditioned by the whole camera height. Only for a level camera, whose image
            // bottom is the sphere's lowest silhouette point.
            let floor = if cam.homography.is_some() {
                cam.ground_z
            } else {
                self.grid.config().prior_z
            };
            let h = c2w.translation.vector.z - floor;
            let down = c2w.rotation * nalgebra::Vector3::y();
            if h > 0.0 && (h - reference.raised_m) / h < 0.5 && down.z < -0.9 {
                let (bx, by) = b.bottom_center();
                reference = Reference {
                    px: Point2::new(bx, by),
                    tangent_sphere_r: reference.raised_m,
                    raised_m: 0.0,
                    raised_sigma_m: 0.0,
                    label: "bottom_tangent",
                };
            }
        }
        let geometric = if let Some(h) = &cam.homography {
            self.by_homography(h, cam, cam_to_world.as_ref(), &reference, sigma_px)
                .map(|e| (e, Method::Homography, cam.ground_z))
        } else if let Some((pose, cov)) = body {
            self.by_ray_cast(f, cam, pose, cov.as_ref(), &reference, sigma_px)
                .map(|(e, z)| (e, Method::RayCast, z))
        } else {
            Err((
                "no_pose",
                format!(
                    "no robot pose near {} and no ground homography for camera {}",
                    f.stamp_ns, f.camera
                ),
            ))
        };
        let mut ranged = None;
        if kind.uses_pinhole_distance()
            && let Some(c2w) = cam_to_world
        {
            ranged = self
                .pinhole_depth(d, class, &cam.model, person.as_ref(), &noise)
                .and_then(|(depth, dsig, px)| {
                    let e = localize::by_pinhole(&cam.model, &c2w, &px, depth, dsig, sigma_px)?;
                    // Height of the ranged point and its sigma, to check it against the
                    // reference height when the range has to stand alone.
                    let ray = cam.model.pixel_to_ray(&px).ok()?;
                    let dir = c2w.rotation * ray.into_inner();
                    let z = c2w.translation.vector.z + dir.z * depth / ray.z;
                    let z_sigma = (dir.z * dsig / ray.z).abs();
                    Some((e, depth, z, z_sigma))
                });
            if ranged.is_none() {
                self.fail("pinhole");
            }
        }
        let (mut est, method, mut ground_z, distance_m) = match (geometric, ranged) {
            (Ok((g, m, z)), Some((r, depth, _, _))) => match localize::fuse(&g, &r) {
                Some(fused) => (fused, m.with_pinhole(), z, Some(depth)),
                None => (g, m, z, None),
            },
            (Ok((g, m, z)), None) => (g, m, z, None),
            (Err(why), Some((r, depth, pz, pz_sigma))) => {
                let z = if cam.homography.is_some() {
                    cam.ground_z
                } else {
                    self.grid.config().prior_z
                };
                // The range along the bearing places it on its own, if the point it gives sits
                // where the class sits (a box in the sky ranged by size would be a ghost).
                let off = pz - (z + reference.raised_m);
                if off.abs() > PINHOLE_HEIGHT_TOLERANCE_M.max(3.0 * pz_sigma) {
                    self.fail(why.0);
                    return Err((
                        why.0,
                        format!(
                            "{}; the size-based range puts it {off:+.2} m off its reference height",
                            why.1
                        ),
                    ));
                }
                self.fail(why.0);
                (r, Method::Pinhole, z, Some(depth))
            }
            (Err(why), None) => {
                self.fail(why.0);
                return Err(why);
            }
        };
        let floor = self.cfg.min_position_sigma_m;
        est.cov += Matrix2::identity() * (floor * floor);
        if est.p.iter().any(|v| !v.is_finite()) || est.cov.iter().any(|v| !v.is_finite()) {
            self.fail(method.as_str());
            return Err((
                "non_finite_estimate",
                format!("{} gave a non-finite position", method.as_str()),
            ));
        }
        if matches!(
            method,
            Method::Homography | Method::HomographyPinhole | Method::Pinhole
        ) {
            ground_z = self
                .grid
                .height_at(est.p.x, est.p.y)
                .map_or(ground_z, |(z, _)| z);
        }
        self.seq += 1;
        let posture = person.as_ref().map(|p| VictimPosture {
            class: pose_class(p.estimate.class),
            view: match p.estimate.view {
                sarmap_body::View::Facing => "facing",
                sarmap_body::View::Profile => "profile",
                sarmap_body::View::Unknown => "unknown",
            }
            .to_owned(),
            measure: "none".to_owned(),
            confidence: p.estimate.confidence,
        });
        Ok(Localized {
            seq: self.seq,
            robot: f.robot.clone(),
            camera: f.camera.clone(),
            stamp_ns: f.stamp_ns,
            frame: f.frame,
            class: class.name.clone(),
            score: d.score,
            method,
            position: [est.p.x, est.p.y, ground_z],
            covariance_xy: [
                est.cov[(0, 0)],
                est.cov[(0, 1)],
                est.cov[(1, 0)],
                est.cov[(1, 1)],
            ],
            reference: reference.label.to_owned(),
            posture,
            skeleton: person.as_ref().map(|p| skeleton_points(&p.skeleton)),
            distance_m,
        })
    }
}
