//! The built-in simulated mission: a `sarmap-sim` scenario played in a loop onto Zenoh from
//! inside the server process, exactly as live agents would publish it.

use crate::ServerError;
use crate::config::{RobotConfig, RobotKind, ServerConfig};
use sarmap_sim::{RealtimeOptions, publish_realtime};
use sarmap_sim::{Scenario, SimRun};
use tokio::sync::watch;
use tokio::task::JoinHandle;

fn scenario(cfg: &ServerConfig) -> Result<Scenario, ServerError> {
    let mut sc =
        Scenario::builtin(&cfg.demo.scenario).map_err(|e| ServerError::Demo(e.to_string()))?;
    sc.mission = cfg.mission.clone();
    Ok(sc)
}

/// The robots the demo publishes as that the config does not list (a robot with hover settings
/// is a drone, every other one a ground robot); none when the demo is off.
pub fn robots(cfg: &ServerConfig) -> Result<Vec<RobotConfig>, ServerError> {
    if !cfg.demo.enabled {
        return Ok(vec![]);
    }
    Ok(scenario(cfg)?
        .robots
        .iter()
        .filter(|r| !cfg.robots.iter().any(|c| c.id == r.id))
        .map(|r| RobotConfig {
            id: r.id.clone(),
            kind: if r.hover.is_some() {
                RobotKind::Drone
            } else {
                RobotKind::Ground
            },
            cameras: vec![],
            noise: None,
        })
        .collect())
}

/// Generates the demo run (its robots: [`robots`]).
pub fn generate(cfg: &ServerConfig) -> Result<SimRun, ServerError> {
    scenario(cfg)?
        .generate(cfg.demo.seed)
        .map_err(|e| ServerError::Demo(e.to_string()))
}

/// Publishes `run` in a loop on `session` until shutdown.
pub fn spawn(
    cfg: &ServerConfig,
    run: SimRun,
    session: sarmap_bus::zenoh::Session,
    mut shutdown: watch::Receiver<bool>,
) -> JoinHandle<()> {
    let publisher =
        sarmap_bus::Publisher::new(session, &cfg.mission, sarmap_protocol::Encoding::Cbor);
    let opts = RealtimeOptions {
        speed: cfg.demo.speed,
        looped: true,
        restamp_to_now: true,
    };
    tracing::info!(
        scenario = %run.scenario,
        messages = run.messages.len(),
        "demo mission publishing over zenoh"
    );
    tokio::spawn(async move {
        tokio::select! {
            _ = crate::stopped(&mut shutdown) => {}
            r = publish_realtime(&publisher, &run, opts) => {
                if let Err(e) = r {
                    tracing::error!("demo publisher stopped: {e}");
                }
            }
        }
    })
}
