//! Robot access on Zenoh: TLS, user/password authentication, the access-control list the
//! server generates from its robots, and the transport's message-size cap.
//!
//! Everything here becomes keys of Zenoh's own configuration (`transport/link/tls`,
//! `transport/auth/usrpwd`, `access_control`, `transport/link/rx/max_message_size`): Zenoh
//! enforces it in its transport and router, before a sample reaches any sarmap code.

use crate::BusError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Smallest accepted `max_message_bytes`: the protocol's payload limit plus room for the key and
/// Zenoh's headers, so every message the protocol could accept still reaches the decoder (which
/// counts the ones it refuses).
pub const MIN_MESSAGE_BYTES: usize = sarmap_protocol::MAX_PAYLOAD_BYTES + 64 * 1024;

/// Default `max_message_bytes` (1 MiB): four times the protocol's payload limit, so an oversized
/// payload up to here still arrives and is counted as `oversized` by the server; beyond it Zenoh
/// drops the message while reassembling it, holding at most this much of it.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 1024 * 1024;

/// `[zenoh.tls]`: certificates for `tls/…` endpoints.
///
/// One certificate and key serve both directions (Zenoh's `listen_*` and `connect_*` keys):
/// a node has one identity, its certificate's common name (a robot's id, or `server`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TlsConfig {
    /// CA certificate (PEM) that signed the peers' certificates.
    pub root_ca_certificate: Option<PathBuf>,
    /// This node's certificate chain (PEM).
    pub certificate: Option<PathBuf>,
    /// This node's private key (PEM; PKCS#8, SEC1 or RSA).
    pub private_key: Option<PathBuf>,
    /// Mutual TLS: a listener refuses peers without a certificate from `root_ca_certificate`,
    /// and this node presents its own certificate when it connects.
    pub enable_mtls: bool,
    /// Check that the certificate of the node connected to names the endpoint's host.
    pub verify_name_on_connect: bool,
}

impl Default for TlsConfig {
    fn default() -> Self {
        TlsConfig {
            root_ca_certificate: None,
            certificate: None,
            private_key: None,
            enable_mtls: false,
            verify_name_on_connect: true,
        }
    }
}

/// `[zenoh.auth]`: Zenoh's user/password authentication (on any link, TCP included).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// This node's user name (a robot: its id, which the server's access control matches).
    pub user: Option<String>,
    /// File holding this node's password on its first line (kept out of the config, which is
    /// often shared or committed).
    pub password_file: Option<PathBuf>,
    /// Listener side: file of `user:password` lines; peers not in it are refused.
    pub dictionary_file: Option<PathBuf>,
}

/// `[zenoh.access_control]`: who may publish and read what on this node.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AccessControlConfig {
    /// Generate Zenoh's access control from the server's `[[robots]]` ([`AccessPolicy`]).
    pub enabled: bool,
    /// Identities (certificate common name or user name) that may read the whole mission, robot
    /// streams and `@server` output, and publish nothing (a recorder, a viewer).
    pub readers: Vec<String>,
    /// Expert escape hatch: a JSON5 file with Zenoh's own `access_control` object, used as is
    /// instead of the generated rules (cannot be combined with `enabled`).
    pub file: Option<PathBuf>,
}

/// What the generated access control allows: each robot publishes only under its own key space
/// (`sarmap/@v1/<mission>/<robot>/**`), readers read, everything else (`@server` included) is
/// denied to every remote peer. The server's own session is local to Zenoh and never filtered,
/// so only the server publishes under `@server`.
#[derive(Debug, Clone, PartialEq)]
pub struct AccessPolicy {
    /// Mission id.
    pub mission: String,
    /// Robot ids (`[[robots]]`); each is matched as certificate common name and as user name.
    pub robots: Vec<String>,
}

impl AccessPolicy {
    /// Zenoh's `access_control` object for this policy and `readers`.
    pub fn to_zenoh_json(&self, readers: &[String]) -> serde_json::Value {
        use serde_json::json;
        let m = &self.mission;
        let root = format!(
            "{}/{}/{m}",
            sarmap_protocol::ROOT,
            sarmap_protocol::VERSION_CHUNK
        );
        let server_out = format!("{root}/{}/**", sarmap_protocol::SERVER_CHUNK);
        let mut rules = vec![
            // The server's subscription must reach a robot: a Zenoh peer only sends a put to a
            // node it knows subscribes to it (wait_for_subscriber relies on it too).
            json!({
                "id": "server-subscriptions",
                "messages": ["declare_subscriber"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": [format!("{root}/**")],
            }),
            json!({
                "id": "read-mission",
                "messages": ["declare_subscriber"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [format!("{root}/**"), server_out.clone()],
            }),
            json!({
                "id": "deliver-mission",
                "messages": ["put"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": [format!("{root}/**"), server_out],
            }),
        ];
        let mut subjects = vec![];
        let mut policies = vec![];
        let mut seen = std::collections::BTreeSet::new();
        for (i, r) in self.robots.iter().enumerate() {
            if !seen.insert(r.as_str()) {
                continue;
            }
            // Ids are indexed: a robot id may contain `-`, so "<id>-put" could collide.
            rules.push(json!({
                "id": format!("robot{i}-put"),
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [format!("{root}/{r}/**")],
            }));
            // Two subjects: properties within one subject must all match, and a robot proves
            // its id either by certificate or by user name.
            subjects.push(json!({"id": format!("robot{i}-cert"), "cert_common_names": [r]}));
            subjects.push(json!({"id": format!("robot{i}-user"), "usernames": [r]}));
            policies.push(json!({
                "id": format!("robot{i}"),
                "rules": [format!("robot{i}-put"), "server-subscriptions"],
                "subjects": [format!("robot{i}-cert"), format!("robot{i}-user")],
            }));
        }
        let mut reader_subjects = vec![];
        for (i, r) in readers.iter().enumerate() {
            subjects.push(json!({"id": format!("reader{i}-cert"), "cert_common_names": [r]}));
            subjects.push(json!({"id": format!("reader{i}-user"), "usernames": [r]}));
            reader_subjects.push(format!("reader{i}-cert"));
            reader_subjects.push(format!("reader{i}-user"));
        }
        if !reader_subjects.is_empty() {
            policies.push(json!({
                "id": "readers",
                "rules": ["read-mission", "deliver-mission", "server-subscriptions"],
                "subjects": reader_subjects,
            }));
        }
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        })
    }
}

fn setting(key: &str, detail: impl Into<String>) -> BusError {
    BusError::Setting {
        key: key.to_string(),
        detail: detail.into(),
    }
}

/// Checks that `path` names a readable file (the error names the key and the path, never the
/// content: these files hold keys and passwords).
fn readable(key: &str, path: &Path) -> Result<(), BusError> {
    std::fs::File::open(path)
        .map(|_| ())
        .map_err(|e| setting(key, format!("cannot read {}: {e}", path.display())))
}

/// Refuses a secret file (private key, password, dictionary) that others can read, as ssh does
/// with keys and the server does with its token file: a loose copy hands the robot's identity to
/// every account on the machine.
fn private(key: &str, path: &Path) -> Result<(), BusError> {
    readable(key, path)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path)
            .map_err(|e| setting(key, format!("cannot read {}: {e}", path.display())))?
            .permissions()
            .mode();
        if mode & 0o077 != 0 {
            return Err(setting(
                key,
                format!(
                    "{} has mode {:o}; others can read it: run `chmod 600 {}`",
                    path.display(),
                    mode & 0o777,
                    path.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Reads the password on the first line of `path`.
pub(crate) fn read_password(path: &Path) -> Result<String, BusError> {
    let key = "zenoh.auth.password_file";
    let text = std::fs::read_to_string(path)
        .map_err(|e| setting(key, format!("cannot read {}: {e}", path.display())))?;
    let pwd = text.lines().next().unwrap_or("").trim().to_string();
    if pwd.is_empty() {
        return Err(setting(
            key,
            format!("{}: the first line (the password) is empty", path.display()),
        ));
    }
    Ok(pwd)
}

/// Link protocols this build has (the `zenoh` dependency's `transport_*` features).
const PROTOCOLS: [&str; 2] = ["tcp", "tls"];

pub(crate) fn check(cfg: &crate::BusConfig) -> Result<(), BusError> {
    let endpoints = cfg
        .listen
        .iter()
        .map(|e| ("zenoh.listen", e))
        .chain(cfg.connect.iter().map(|e| ("zenoh.connect", e)));
    let (mut tls_listen, mut tls_connect) = (false, false);
    for (key, e) in endpoints {
        let proto = e.split_once('/').map(|(p, _)| p).unwrap_or("");
        if !PROTOCOLS.contains(&proto) {
            return Err(setting(
                key,
                format!("endpoint {e:?}: this build speaks tcp/… and tls/… only"),
            ));
        }
        if proto == "tls" {
            if key == "zenoh.listen" {
                tls_listen = true;
            } else {
                tls_connect = true;
            }
        }
    }
    let t = &cfg.tls;
    if (tls_connect || t.enable_mtls) && t.root_ca_certificate.is_none() {
        return Err(setting(
            "zenoh.tls.root_ca_certificate",
            "missing: a tls/… connect endpoint and mTLS need the CA certificate that signed \
             the peers' certificates",
        ));
    }
    if t.certificate.is_some() != t.private_key.is_some() {
        return Err(setting(
            "zenoh.tls",
            "certificate and private_key go together: set both or neither",
        ));
    }
    if (tls_listen || t.enable_mtls) && t.certificate.is_none() {
        let why = if tls_listen {
            "a tls/… listen endpoint needs this node's certificate and private_key"
        } else {
            "enable_mtls needs this node's certificate and private_key"
        };
        return Err(setting("zenoh.tls.certificate", format!("missing: {why}")));
    }
    for (key, p) in [
        ("zenoh.tls.root_ca_certificate", &t.root_ca_certificate),
        ("zenoh.tls.certificate", &t.certificate),
    ] {
        if let Some(p) = p {
            readable(key, p)?;
        }
    }
    if let Some(p) = &t.private_key {
        private("zenoh.tls.private_key", p)?;
    }
    let a = &cfg.auth;
    if a.user.is_some() != a.password_file.is_some() {
        return Err(setting(
            "zenoh.auth",
            "user and password_file go together: set both or neither",
        ));
    }
    if let Some(u) = &a.user
        && !sarmap_protocol::is_valid_id(u)
    {
        return Err(setting(
            "zenoh.auth.user",
            format!("{u:?}: must be 1-64 characters of [A-Za-z0-9_-] (a robot id)"),
        ));
    }
    if let Some(p) = &a.password_file {
        private("zenoh.auth.password_file", p)?;
        read_password(p)?;
    }
    if let Some(p) = &a.dictionary_file {
        private("zenoh.auth.dictionary_file", p)?;
    }
    let ac = &cfg.access_control;
    if ac.enabled && ac.file.is_some() {
        return Err(setting(
            "zenoh.access_control",
            "enabled (generated rules) and file (your own rules) exclude each other",
        ));
    }
    if ac.enabled && !t.enable_mtls && a.dictionary_file.is_none() {
        return Err(setting(
            "zenoh.access_control.enabled",
            "the generated rules know robots by certificate common name or user name: \
             set zenoh.tls.enable_mtls or zenoh.auth.dictionary_file, or every robot is denied",
        ));
    }
    for r in &ac.readers {
        if !sarmap_protocol::is_valid_id(r) {
            return Err(setting(
                "zenoh.access_control.readers",
                format!("{r:?}: must be 1-64 characters of [A-Za-z0-9_-]"),
            ));
        }
    }
    if let Some(p) = &ac.file {
        readable("zenoh.access_control.file", p)?;
    }
    if cfg.max_message_bytes < MIN_MESSAGE_BYTES {
        return Err(setting(
            "zenoh.max_message_bytes",
            format!(
                "{}: must be at least {MIN_MESSAGE_BYTES} (the protocol's payload limit plus headers)",
                cfg.max_message_bytes
            ),
        ));
    }
    Ok(())
}

/// JSON string of a path (for `insert_json5`).
fn path_json(p: &Path) -> String {
    serde_json::Value::String(p.display().to_string()).to_string()
}

/// Adds the access settings of `cfg` (and the generated rules of `policy`) to `c`.
pub(crate) fn apply(
    cfg: &crate::BusConfig,
    policy: Option<&AccessPolicy>,
    c: &mut zenoh::Config,
) -> Result<(), BusError> {
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value).map_err(|e| BusError::Config {
            key: key.to_string(),
            value: value.clone(),
            detail: e.to_string(),
        })
    };
    set(
        c,
        "transport/link/rx/max_message_size",
        cfg.max_message_bytes.to_string(),
    )?;
    let t = &cfg.tls;
    if let Some(p) = &t.root_ca_certificate {
        set(c, "transport/link/tls/root_ca_certificate", path_json(p))?;
    }
    if let (Some(cert), Some(key)) = (&t.certificate, &t.private_key) {
        for side in ["listen", "connect"] {
            set(
                c,
                &format!("transport/link/tls/{side}_certificate"),
                path_json(cert),
            )?;
            set(
                c,
                &format!("transport/link/tls/{side}_private_key"),
                path_json(key),
            )?;
        }
    }
    set(
        c,
        "transport/link/tls/enable_mtls",
        t.enable_mtls.to_string(),
    )?;
    set(
        c,
        "transport/link/tls/verify_name_on_connect",
        t.verify_name_on_connect.to_string(),
    )?;
    let a = &cfg.auth;
    if let (Some(user), Some(pf)) = (&a.user, &a.password_file) {
        let pwd = read_password(pf)?;
        // Inserted together: Zenoh's validator refuses a user without a password.
        let value = serde_json::json!({
            "user": user,
            "password": pwd,
            "dictionary_file": a.dictionary_file.as_ref().map(|p| p.display().to_string()),
        });
        c.insert_json5("transport/auth/usrpwd", &value.to_string())
            .map_err(|e| BusError::Config {
                key: "transport/auth/usrpwd".into(),
                // Never the password.
                value: format!("{{user: {user:?}, password: <from {}>}}", pf.display()),
                detail: e.to_string(),
            })?;
    } else if let Some(d) = &a.dictionary_file {
        set(c, "transport/auth/usrpwd/dictionary_file", path_json(d))?;
    }
    let ac = &cfg.access_control;
    if let Some(file) = &ac.file {
        let text = std::fs::read_to_string(file).map_err(|e| {
            setting(
                "zenoh.access_control.file",
                format!("cannot read {}: {e}", file.display()),
            )
        })?;
        c.insert_json5("access_control", &text).map_err(|e| {
            setting(
                "zenoh.access_control.file",
                format!("{}: not a Zenoh access_control object: {e}", file.display()),
            )
        })?;
    } else if ac.enabled {
        let Some(policy) = policy else {
            return Err(setting(
                "zenoh.access_control.enabled",
                "the rules are generated from the server's [[robots]]: only `sarmap serve` can \
                 enable them (use access_control.file elsewhere)",
            ));
        };
        set(
            c,
            "access_control",
            policy.to_zenoh_json(&ac.readers).to_string(),
        )?;
    }
    Ok(())
}
