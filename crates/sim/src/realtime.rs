//! Publishing a run onto Zenoh at wall-clock pace (or as fast as possible), endlessly if asked.

use sarmap_bus::Publisher;

use crate::{SimError, SimRun};

/// How to publish a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RealtimeOptions {
    /// Time scale: 1 = real time, 10 = ten times faster; `f64::INFINITY` = as fast as possible.
    pub speed: f64,
    /// Loop the run forever (stamps and frame numbers keep increasing across loops).
    pub looped: bool,
    /// Re-time the stamps onto the wall clock at publish: the run starts now and its time runs
    /// ×`speed` (what a live agent would stamp, so a live server accepts them at any finite
    /// speed; motion looks `speed` times faster). Refused with an infinite speed, where no
    /// wall-clock time exists to stamp with.
    pub restamp_to_now: bool,
}

impl Default for RealtimeOptions {
    fn default() -> Self {
        RealtimeOptions {
            speed: 1.0,
            looped: false,
            restamp_to_now: true,
        }
    }
}

/// Publishes the run's messages in delivery order, sleeping so relative timing is kept ×`speed`.
/// Returns the number of messages published (never returns when `looped`, unless publishing
/// fails).
pub async fn publish_realtime(
    publisher: &Publisher,
    run: &SimRun,
    opts: RealtimeOptions,
) -> Result<u64, SimError> {
    // Also refuses NaN, which compares false with everything.
    if opts.speed.is_nan() || opts.speed <= 0.0 {
        return Err(SimError::Invalid {
            field: "speed".into(),
            reason: format!("{} must be > 0", opts.speed),
        });
    }
    if opts.restamp_to_now && !opts.speed.is_finite() {
        return Err(SimError::Invalid {
            field: "speed".into(),
            reason: "as fast as possible has no wall-clock time to stamp with: a live server \
                     would refuse or drop the scenario's own stamps as late; use a finite speed \
                     (stamps re-timed to now) or record to a file"
                .into(),
        });
    }
    let span = (run.end_ns - run.start_ns).max(1);
    let frames = run.frame_span();
    let mut count = 0u64;
    let mut lap = 0i64;
    let wall0 = tokio::time::Instant::now();
    let shift0 = if opts.restamp_to_now {
        sarmap_bus::now_ns() - run.start_ns
    } else {
        0
    };
    loop {
        for (t, m) in &run.messages {
            let rel = (t - run.start_ns + lap * span) as f64 / 1e9;
            // Scenario time maps onto the wall clock through the same affine map for every
            // message, so poses and detections stay consistent at any speed.
            let dt = if opts.restamp_to_now {
                shift0 + run.start_ns + (rel / opts.speed * 1e9) as i64 - t
            } else {
                lap * span
            };
            if opts.speed.is_finite() {
                let due = wall0 + std::time::Duration::from_secs_f64((rel / opts.speed).max(0.0));
                tokio::time::sleep_until(due).await;
            }
            let mut m = m.clone();
            crate::engine::restamp(&mut m, dt, lap as u64 * frames);
            publisher
                .publish(&m)
                .await
                .map_err(|e| SimError::Publish(e.to_string()))?;
            count += 1;
        }
        if !opts.looped {
            return Ok(count);
        }
        lap += 1;
    }
}
