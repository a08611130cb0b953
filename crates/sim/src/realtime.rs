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
    /// Shift the stamps so the run starts now (what a live agent would stamp).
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
        let dt = shift0 + lap * span;
        for (t, m) in &run.messages {
            let rel = (t - run.start_ns + lap * span) as f64 / 1e9;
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
