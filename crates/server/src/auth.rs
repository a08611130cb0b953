//! Crew access on HTTP: roles, bearer tokens, browser sessions, the Origin rule, rate limits,
//! and the count of every refusal (docs/server.md, "Crew access").
//!
//! Tokens are 32 bytes from the OS RNG, base64url. The server keeps only their SHA-256 and
//! compares digests in constant time. The operator token of the quick start is the one secret
//! kept in clear, in a file of mode 0600 under `var/`, because a person must be able to find it
//! again to log in; every other token is configured by its digest only.

use base64::Engine as _;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::net::IpAddr;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use std::time::Instant;
use subtle::ConstantTimeEq;

/// What a principal may do. `Operator` may do everything a `Viewer` may.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Reads the map, the live push, the exports and the metrics.
    Viewer,
    /// Also writes: crew actions and every other non-GET request.
    Operator,
}

impl Role {
    /// The role's name as in the config and the API.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
        }
    }
}

/// One `[[auth.tokens]]` entry: a token known by its digest only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokenConfig {
    /// Who holds it (shown in the UI, counted in the write rate limit; 1-64 of [A-Za-z0-9_-]).
    pub name: String,
    /// `viewer` or `operator`.
    pub role: Role,
    /// SHA-256 of the token, 64 lowercase hex digits (`sarmap token` prints it).
    pub sha256: String,
}

/// The `[auth]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// File holding the operator token (created on first start, mode 0600). Absent: next to
    /// the database, `sarmap-operator.token` in `store.path`'s folder.
    pub operator_token_file: Option<PathBuf>,
    /// File keeping the browser sessions across restarts, by digest (mode 0600). Absent: next
    /// to the database, `sarmap-sessions.json`.
    pub sessions_file: Option<PathBuf>,
    /// Further tokens, by digest.
    pub tokens: Vec<TokenConfig>,
    /// Let requests without credentials read (every GET but the session); writes still need an
    /// operator. Off by default: the map shows where people are.
    pub anonymous_viewer: bool,
    /// Lifetime of a browser session, s (a shift by default).
    pub session_ttl_s: u64,
    /// Mark the session cookie `Secure` (set it when a TLS reverse proxy serves the UI).
    pub cookie_secure: bool,
    /// Failed authentications (bad token, bad login) allowed per client address and minute;
    /// beyond it that address gets 429 on any authenticated request until the budget refills.
    pub failed_auth_per_minute: u32,
    /// Writes allowed per token and minute (burst of the same size), 429 beyond.
    pub writes_per_minute: u32,
}

impl Default for AuthConfig {
    fn default() -> Self {
        AuthConfig {
            operator_token_file: None,
            sessions_file: None,
            tokens: vec![],
            anonymous_viewer: false,
            session_ttl_s: 12 * 3600,
            cookie_secure: false,
            failed_auth_per_minute: 20,
            writes_per_minute: 120,
        }
    }
}

/// Why `[auth]` was refused.
#[derive(Debug, Clone, PartialEq)]
pub struct AuthConfigError {
    /// Key.
    pub key: &'static str,
    /// Value as written.
    pub value: String,
    /// What is wrong.
    pub reason: &'static str,
}

impl AuthConfig {
    /// Checks what serde cannot: names, digests, duplicates, ranges.
    pub fn check(&self) -> Result<(), AuthConfigError> {
        let bad = |key, value: &str, reason| AuthConfigError {
            key,
            value: value.to_string(),
            reason,
        };
        let mut names = HashSet::new();
        let mut digests = HashSet::new();
        for t in &self.tokens {
            if !sarmap_protocol::is_valid_id(&t.name) {
                return Err(bad(
                    "auth.tokens.name",
                    &t.name,
                    "must be 1-64 characters of [A-Za-z0-9_-]",
                ));
            }
            if t.name == OPERATOR_NAME {
                return Err(bad(
                    "auth.tokens.name",
                    &t.name,
                    "is the name of the operator token file's token",
                ));
            }
            if !names.insert(t.name.as_str()) {
                return Err(bad("auth.tokens.name", &t.name, "duplicate token name"));
            }
            if t.sha256.len() != 64
                || !t
                    .sha256
                    .bytes()
                    .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
            {
                return Err(bad(
                    "auth.tokens.sha256",
                    &t.sha256,
                    "must be 64 lowercase hex digits (the SHA-256 `sarmap token` prints)",
                ));
            }
            if !digests.insert(t.sha256.as_str()) {
                return Err(bad(
                    "auth.tokens.sha256",
                    &t.sha256,
                    "duplicate token digest",
                ));
            }
        }
        if self.session_ttl_s == 0 {
            return Err(bad("auth.session_ttl_s", "0", "must be at least 1"));
        }
        if self.failed_auth_per_minute == 0 {
            return Err(bad(
                "auth.failed_auth_per_minute",
                "0",
                "must be at least 1",
            ));
        }
        if self.writes_per_minute == 0 {
            return Err(bad("auth.writes_per_minute", "0", "must be at least 1"));
        }
        Ok(())
    }

    /// The operator token file in effect for a database at `db`.
    pub fn operator_token_path(&self, db: &Path) -> PathBuf {
        self.operator_token_file
            .clone()
            .unwrap_or_else(|| beside(db, "sarmap-operator.token"))
    }

    /// The sessions file in effect for a database at `db`.
    pub fn sessions_path(&self, db: &Path) -> PathBuf {
        self.sessions_file
            .clone()
            .unwrap_or_else(|| beside(db, "sarmap-sessions.json"))
    }
}

fn beside(db: &Path, name: &str) -> PathBuf {
    match db.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.join(name),
        _ => PathBuf::from(name),
    }
}

/// Name under which the operator token file's token appears (UI, rate limit).
pub const OPERATOR_NAME: &str = "operator";
/// Name of the browser session cookie.
pub const COOKIE: &str = "sarmap_session";
/// Most bytes of a crew action's `author`.
pub const AUTHOR_MAX_BYTES: usize = 64;
/// Most bytes of a crew note.
pub const NOTE_MAX_BYTES: usize = sarmap_fusion::MAX_NOTE_BYTES;
/// Most live browser sessions; the oldest is dropped beyond it.
const MAX_SESSIONS: usize = 10_000;
/// Most client addresses or tokens a rate limiter remembers (full budgets are forgotten first).
const MAX_LIMITER_KEYS: usize = 10_000;

/// A new random token: 32 bytes from the OS RNG, base64url without padding (43 characters).
pub fn new_token() -> Result<String, AuthError> {
    let mut b = [0u8; 32];
    getrandom::fill(&mut b).map_err(|e| AuthError(format!("OS random number generator: {e}")))?;
    Ok(base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(b))
}

/// SHA-256 of a token, lowercase hex (the form `[[auth.tokens]]` takes).
pub fn token_sha256_hex(token: &str) -> String {
    Sha256::digest(token.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

fn from_hex(h: &str) -> Option<[u8; 32]> {
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(h.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(out)
}

/// Setting up crew access failed (the server does not start).
#[derive(Debug, Clone, thiserror::Error)]
#[error("crew access: {0}")]
pub struct AuthError(pub String);

/// The operator token at start: created now (to be shown once) or found in its file.
pub enum OperatorToken {
    /// Created on this start; the one time the secret is handed out.
    Created(String),
    /// Kept from an earlier start in this file.
    Existing,
}

impl std::fmt::Debug for OperatorToken {
    // Never the secret: a `{:?}` in a log line must not leak it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OperatorToken::Created(_) => f.write_str("Created(..)"),
            OperatorToken::Existing => f.write_str("Existing"),
        }
    }
}

/// Reads the operator token file, creating it (mode 0600) with a new token if it is absent.
pub fn load_or_create_operator_token(path: &Path) -> Result<(String, OperatorToken), AuthError> {
    let ctx = |what: &str, e: std::io::Error| AuthError(format!("{what} {}: {e}", path.display()));
    match std::fs::read_to_string(path) {
        Ok(text) => {
            check_private(path)?;
            let token = text.trim().to_string();
            if token.len() < 32 {
                return Err(AuthError(format!(
                    "operator token file {} holds no token of at least 32 characters: delete it to have a new one made",
                    path.display()
                )));
            }
            Ok((token, OperatorToken::Existing))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| ctx("creating the folder of", e))?;
            }
            let token = new_token()?;
            let mut opts = std::fs::OpenOptions::new();
            opts.write(true).create_new(true);
            #[cfg(unix)]
            {
                use std::os::unix::fs::OpenOptionsExt;
                opts.mode(0o600);
            }
            let mut f = opts.open(path).map_err(|e| ctx("creating", e))?;
            std::io::Write::write_all(&mut f, format!("{token}\n").as_bytes())
                .and_then(|()| f.sync_all())
                .map_err(|e| ctx("writing", e))?;
            Ok((token.clone(), OperatorToken::Created(token)))
        }
        Err(e) => Err(ctx("reading", e)),
    }
}

/// The sessions kept by an earlier start, less the expired ones and those of tokens no longer
/// configured.
fn load_sessions(
    path: &Path,
    tokens: &[([u8; 32], Role, String)],
) -> Result<HashMap<[u8; 32], Session>, AuthError> {
    let text = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(HashMap::new()),
        Err(e) => return Err(AuthError(format!("reading {}: {e}", path.display()))),
    };
    check_private(path)?;
    let file: SessionsFile = match serde_json::from_slice(&text) {
        Ok(f) => f,
        Err(e) => {
            // Sessions are a convenience: a damaged file means signing in again, not no server.
            tracing::warn!(file = %path.display(), "sessions file unreadable, starting without: {e}");
            return Ok(HashMap::new());
        }
    };
    let now = unix_now();
    Ok(file
        .sessions
        .into_iter()
        .filter(|(_, v)| v.expires > now && tokens.iter().any(|(_, _, n)| *n == v.name))
        .filter_map(|(k, v)| Some((from_hex(&k)?, v)))
        .collect())
}

/// Refuses a token file others can read (as ssh does with keys): a copy with loose permissions
/// hands the map to every account on the station.
fn check_private(path: &Path) -> Result<(), AuthError> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path)
            .map_err(|e| AuthError(format!("reading {}: {e}", path.display())))?
            .permissions()
            .mode();
        if mode & 0o077 != 0 {
            return Err(AuthError(format!(
                "secret file {} has mode {:o}; others can read it: run `chmod 600 {}`",
                path.display(),
                mode & 0o777,
                path.display()
            )));
        }
    }
    Ok(())
}

/// Who a request acts as.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// Role.
    pub role: Role,
    /// Token name.
    pub name: String,
    /// Whether it came from the session cookie (a browser) rather than a bearer token.
    pub via_cookie: bool,
}

/// A browser session, keyed by the digest of its cookie value. The role is not kept: it is
/// the token's, looked up by name, so a token taken out of the config ends its sessions.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Session {
    name: String,
    /// Unix seconds.
    expires: u64,
}

/// The sessions file: digests only, so reading it gives no usable cookie.
#[derive(Debug, Default, Serialize, Deserialize)]
struct SessionsFile {
    sessions: BTreeMap<String, Session>,
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

fn hex(d: &[u8; 32]) -> String {
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// Writes `bytes` to `path` through a private temporary file and a rename (never half a file).
fn write_private(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension("tmp");
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        opts.mode(0o600);
    }
    let mut f = opts.open(&tmp)?;
    std::io::Write::write_all(&mut f, bytes)?;
    f.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// A token budget per key, refilled continuously.
struct Limiter {
    per_minute: f64,
    buckets: HashMap<String, (f64, Instant)>,
}

impl Limiter {
    fn new(per_minute: u32) -> Self {
        Limiter {
            per_minute: per_minute as f64,
            buckets: HashMap::new(),
        }
    }

    fn level(&mut self, key: &str, now: Instant) -> f64 {
        let cap = self.per_minute;
        let (tokens, at) = self.buckets.get(key).copied().unwrap_or((cap, now));
        let t = (tokens + now.duration_since(at).as_secs_f64() * cap / 60.0).min(cap);
        if self.buckets.len() >= MAX_LIMITER_KEYS && !self.buckets.contains_key(key) {
            // Keys with a full budget carry no information: forget them first.
            self.buckets.retain(|_, (tk, at)| {
                *tk + now.duration_since(*at).as_secs_f64() * cap / 60.0 < cap
            });
            if self.buckets.len() >= MAX_LIMITER_KEYS {
                self.buckets.clear();
            }
        }
        self.buckets.insert(key.to_string(), (t, now));
        t
    }

    /// Whether `key` has budget left, without spending it.
    fn allows(&mut self, key: &str) -> bool {
        self.level(key, Instant::now()) >= 1.0
    }

    /// Spends one unit of `key`'s budget; false when there was none.
    fn take(&mut self, key: &str) -> bool {
        let now = Instant::now();
        let t = self.level(key, now);
        if t >= 1.0 {
            self.buckets.insert(key.to_string(), (t - 1.0, now));
            true
        } else {
            false
        }
    }
}

/// Runtime crew access: the known digests, the sessions, the limiters, the refusal counts.
pub struct Auth {
    /// Configuration in effect.
    pub cfg: AuthConfig,
    /// Where the operator token is kept.
    pub operator_token_path: PathBuf,
    /// Where the sessions are kept.
    pub sessions_path: PathBuf,
    tokens: Vec<([u8; 32], Role, String)>,
    sessions: Mutex<HashMap<[u8; 32], Session>>,
    failures: Mutex<Limiter>,
    writes: Mutex<Limiter>,
    refused: Mutex<BTreeMap<(u16, &'static str), u64>>,
    logged: Mutex<HashSet<&'static str>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A refusal's outcome of [`Auth::authenticate`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// A bearer token that matches none (401).
    BadToken,
    /// The client address used up its failed-authentication budget (429).
    RateLimited,
}

impl Auth {
    /// Crew access for `cfg` with the operator token read from (or created in) its file.
    pub fn start(cfg: &AuthConfig, db: &Path) -> Result<(Auth, OperatorToken), AuthError> {
        let path = cfg.operator_token_path(db);
        let (token, made) = load_or_create_operator_token(&path)?;
        let mut tokens = vec![(digest(&token), Role::Operator, OPERATOR_NAME.to_string())];
        for t in &cfg.tokens {
            let d = from_hex(&t.sha256)
                .ok_or_else(|| AuthError(format!("auth.tokens `{}`: sha256 is not hex", t.name)))?;
            tokens.push((d, t.role, t.name.clone()));
        }
        let sessions_path = cfg.sessions_path(db);
        let sessions = load_sessions(&sessions_path, &tokens)?;
        Ok((
            Auth {
                cfg: cfg.clone(),
                operator_token_path: path,
                sessions_path,
                tokens,
                sessions: Mutex::new(sessions),
                failures: Mutex::new(Limiter::new(cfg.failed_auth_per_minute)),
                writes: Mutex::new(Limiter::new(cfg.writes_per_minute)),
                refused: Mutex::new(BTreeMap::new()),
                logged: Mutex::new(HashSet::new()),
            },
            made,
        ))
    }

    /// The token with this secret, compared against every known digest in constant time.
    pub fn verify_token(&self, token: &str) -> Option<(Role, String)> {
        let d = digest(token);
        let mut found = None;
        // Every digest is compared, match or not: the time does not tell which one matched.
        for (known, role, name) in &self.tokens {
            if bool::from(known.ct_eq(&d)) {
                found = Some((*role, name.clone()));
            }
        }
        found
    }

    /// Whether `client` may still try to authenticate.
    pub fn may_try(&self, client: IpAddr) -> bool {
        lock(&self.failures).allows(&client.to_string())
    }

    /// Counts a failed authentication of `client`.
    pub fn failed(&self, client: IpAddr) {
        lock(&self.failures).take(&client.to_string());
    }

    /// Spends one write of `name`'s budget; false when it is used up.
    pub fn take_write(&self, name: &str) -> bool {
        lock(&self.writes).take(name)
    }

    /// A bearer token's principal; failures count against `client`.
    pub fn authenticate_bearer(&self, client: IpAddr, token: &str) -> Result<Principal, Refusal> {
        if !self.may_try(client) {
            return Err(Refusal::RateLimited);
        }
        match self.verify_token(token) {
            Some((role, name)) => Ok(Principal {
                role,
                name,
                via_cookie: false,
            }),
            None => {
                self.failed(client);
                Err(Refusal::BadToken)
            }
        }
    }

    /// Opens a browser session for a verified token; returns the cookie's secret value.
    pub fn open_session(&self, name: &str) -> Result<String, AuthError> {
        let id = new_token()?;
        let now = unix_now();
        let mut s = lock(&self.sessions);
        s.retain(|_, v| v.expires > now);
        if s.len() >= MAX_SESSIONS
            && let Some(oldest) = s.iter().min_by_key(|(_, v)| v.expires).map(|(k, _)| *k)
        {
            s.remove(&oldest);
        }
        s.insert(
            digest(&id),
            Session {
                name: name.to_string(),
                expires: now + self.cfg.session_ttl_s,
            },
        );
        self.save_sessions(&s);
        Ok(id)
    }

    /// The principal of a live session cookie.
    pub fn session(&self, id: &str) -> Option<Principal> {
        let now = unix_now();
        let s = lock(&self.sessions);
        let v = s.get(&digest(id)).filter(|v| v.expires > now)?;
        let role = self.role_of(&v.name)?;
        Some(Principal {
            role,
            name: v.name.clone(),
            via_cookie: true,
        })
    }

    fn role_of(&self, name: &str) -> Option<Role> {
        self.tokens
            .iter()
            .find(|(_, _, n)| n == name)
            .map(|(_, r, _)| *r)
    }

    /// Ends a session (sign-out).
    pub fn close_session(&self, id: &str) {
        let mut s = lock(&self.sessions);
        if s.remove(&digest(id)).is_some() {
            self.save_sessions(&s);
        }
    }

    /// Keeps the sessions for the next start; a failure costs the crews a new login after a
    /// restart, not the session now, so it is logged, not refused.
    fn save_sessions(&self, s: &HashMap<[u8; 32], Session>) {
        let file = SessionsFile {
            sessions: s.iter().map(|(k, v)| (hex(k), v.clone())).collect(),
        };
        let r = serde_json::to_vec(&file)
            .map_err(std::io::Error::other)
            .and_then(|b| write_private(&self.sessions_path, &b));
        if let Err(e) = r {
            tracing::warn!(
                file = %self.sessions_path.display(),
                "browser sessions not saved (they end at the next restart): {e}"
            );
        }
    }

    /// The `Set-Cookie` value opening a session.
    pub fn cookie(&self, id: &str) -> String {
        format!(
            "{COOKIE}={id}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}{}",
            self.cfg.session_ttl_s,
            if self.cfg.cookie_secure {
                "; Secure"
            } else {
                ""
            }
        )
    }

    /// The `Set-Cookie` value ending a session.
    pub fn clear_cookie(&self) -> String {
        format!(
            "{COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0{}",
            if self.cfg.cookie_secure {
                "; Secure"
            } else {
                ""
            }
        )
    }

    /// Counts a refusal; logs the first one of each reason (later ones are only counted, so a
    /// flood of bad requests is no flood of log lines).
    pub fn refused(&self, status: u16, reason: &'static str, client: IpAddr, path: &str) {
        *lock(&self.refused).entry((status, reason)).or_default() += 1;
        if lock(&self.logged).insert(reason) {
            tracing::warn!(
                status,
                reason,
                client = %client,
                path,
                "HTTP request refused (first of this reason; every one is counted in sarmap_http_refused_total)"
            );
        }
    }

    /// Refusals so far by (status, reason).
    pub fn refusals(&self) -> BTreeMap<(u16, &'static str), u64> {
        lock(&self.refused).clone()
    }

    /// Appends `sarmap_http_refused_total` to a Prometheus exposition.
    pub fn render_metrics(&self, out: &mut String) {
        use std::fmt::Write as _;
        let _ = writeln!(
            out,
            "# HELP sarmap_http_refused_total HTTP requests refused, by status and reason.\n# TYPE sarmap_http_refused_total counter"
        );
        for ((status, reason), n) in self.refusals() {
            let _ = writeln!(
                out,
                "sarmap_http_refused_total{{status=\"{status}\",reason=\"{reason}\"}} {n}"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_token_verifies_by_its_digest_and_nothing_else_does() {
        let dir = tempfile::tempdir().unwrap();
        let viewer = new_token().unwrap();
        let cfg = AuthConfig {
            tokens: vec![TokenConfig {
                name: "medic-1".into(),
                role: Role::Viewer,
                sha256: token_sha256_hex(&viewer),
            }],
            ..AuthConfig::default()
        };
        cfg.check().unwrap();
        let (auth, made) = Auth::start(&cfg, &dir.path().join("m.db")).unwrap();
        let OperatorToken::Created(op) = made else {
            panic!("no token made")
        };
        assert_eq!(op.len(), 43);
        assert_eq!(
            auth.verify_token(&op),
            Some((Role::Operator, OPERATOR_NAME.into()))
        );
        assert_eq!(
            auth.verify_token(&viewer),
            Some((Role::Viewer, "medic-1".into()))
        );
        assert_eq!(auth.verify_token("garbage"), None);
        assert_eq!(auth.verify_token(&op[..42]), None);
        // A second start reads the same token and makes none.
        let (again, made) = Auth::start(&cfg, &dir.path().join("m.db")).unwrap();
        assert!(matches!(made, OperatorToken::Existing));
        assert!(again.verify_token(&op).is_some());
    }

    #[cfg(unix)]
    #[test]
    fn the_token_file_is_private_and_a_readable_one_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t");
        load_or_create_operator_token(&p).unwrap();
        let mode = std::fs::metadata(&p).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = load_or_create_operator_token(&p).unwrap_err();
        assert!(e.0.contains("chmod 600"), "{e}");
    }

    #[test]
    fn the_failure_budget_runs_out_and_is_per_address() {
        let mut l = Limiter::new(3);
        for _ in 0..3 {
            assert!(l.take("a"));
        }
        assert!(!l.take("a"));
        assert!(!l.allows("a"));
        assert!(l.allows("b"));
    }

    #[test]
    fn config_refuses_bad_digests_and_duplicates() {
        let t = |name: &str, sha: &str| TokenConfig {
            name: name.into(),
            role: Role::Viewer,
            sha256: sha.into(),
        };
        let ok = "a".repeat(64);
        let cfg = |tokens| AuthConfig {
            tokens,
            ..AuthConfig::default()
        };
        assert_eq!(
            cfg(vec![t("x", "abc")]).check().unwrap_err().key,
            "auth.tokens.sha256"
        );
        assert_eq!(
            cfg(vec![t("x", &ok), t("x", &"b".repeat(64))])
                .check()
                .unwrap_err()
                .reason,
            "duplicate token name"
        );
        assert_eq!(
            cfg(vec![t("x", &ok), t("y", &ok)])
                .check()
                .unwrap_err()
                .reason,
            "duplicate token digest"
        );
        assert_eq!(
            cfg(vec![t("operator", &ok)]).check().unwrap_err().key,
            "auth.tokens.name"
        );
        assert!(cfg(vec![t("x", &ok)]).check().is_ok());
    }
}
