//! Access control: API keys sent as bearer tokens, each with a role.
//!
//! Keys come from a file (`--api-keys-file`) and/or the environment (`FOCUSREG_API_KEYS`), one
//! `role:key` entry per line (file) or per comma (environment); `#` starts a comment line.
//! Roles: `admin` may do everything (upload and delete models too), `client` may list, get and
//! register. A presented key is compared with every configured key in constant time (no early
//! exit on the first differing byte, and no early exit on the first matching key), so response
//! times do not tell an attacker how much of a guess was right.
//!
//! With no key configured, access control is off (the embedded default stays usable on a
//! workstation); the server warns about it at start-up.

use std::path::Path;

use subtle::ConstantTimeEq;

use super::error::ServiceError;

/// What a key may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    /// List, get and register.
    Client,
    /// Everything a client may, plus upload and delete.
    Admin,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Client => "client",
            Role::Admin => "admin",
        }
    }

    fn parse(s: &str) -> Option<Role> {
        match s {
            "client" => Some(Role::Client),
            "admin" => Some(Role::Admin),
            _ => None,
        }
    }
}

/// Shortest key accepted: a short key is guessable whatever the comparison.
pub const MIN_KEY_LEN: usize = 16;

/// The configured keys. Empty means access control is off.
#[derive(Clone, Default)]
pub struct ApiKeys {
    keys: Vec<(Role, Vec<u8>)>,
}

impl std::fmt::Debug for ApiKeys {
    // Never print the keys themselves.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ApiKeys({} keys)", self.keys.len())
    }
}

impl ApiKeys {
    /// Parses `role:key` entries separated by newlines or commas; blank entries and lines
    /// starting with `#` are skipped. `origin` names the source in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, String> {
        let mut keys = Vec::new();
        for (n, entry) in text.split(['\n', ',']).enumerate() {
            let entry = entry.trim();
            if entry.is_empty() || entry.starts_with('#') {
                continue;
            }
            let (role, key) =
                entry.split_once(':').ok_or_else(|| format!("{origin}: entry {} is not role:key", n + 1))?;
            let role = Role::parse(role.trim()).ok_or_else(|| {
                format!("{origin}: entry {}: unknown role {:?} (admin or client)", n + 1, role)
            })?;
            let key = key.trim();
            if key.len() < MIN_KEY_LEN || !key.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(format!(
                    "{origin}: entry {}: a key must be at least {MIN_KEY_LEN} printable ASCII characters",
                    n + 1
                ));
            }
            keys.push((role, key.as_bytes().to_vec()));
        }
        Ok(Self { keys })
    }

    /// The keys of a file and of an environment value together.
    pub fn load(file: Option<&Path>, env: Option<&str>) -> Result<Self, String> {
        let mut all = Self::default();
        if let Some(path) = file {
            let text =
                std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
            let parsed = Self::parse(&text, &path.display().to_string())?;
            if parsed.keys.is_empty() {
                return Err(format!("{}: no keys in the file", path.display()));
            }
            all.keys.extend(parsed.keys);
        }
        if let Some(text) = env {
            all.keys.extend(Self::parse(text, "FOCUSREG_API_KEYS")?.keys);
        }
        Ok(all)
    }

    pub fn enabled(&self) -> bool {
        !self.keys.is_empty()
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// The role of a presented key, comparing with every key in constant time.
    pub fn role_of(&self, presented: &[u8]) -> Option<Role> {
        let mut found: Option<Role> = None;
        for (role, key) in &self.keys {
            let eq: bool = key.as_slice().ct_eq(presented).into();
            // No short-circuit: every key is compared whatever matched before.
            if eq && found.is_none_or(|f| *role > f) {
                found = Some(*role);
            }
        }
        found
    }

    /// Checks an `Authorization` value (`Bearer <key>`) for an operation that needs `needed`.
    /// Missing or unknown keys are UNAUTHENTICATED, a known key of too small a role is
    /// PERMISSION_DENIED. Always `Ok` when access control is off.
    pub fn authorize(&self, authorization: Option<&[u8]>, needed: Role) -> Result<Role, ServiceError> {
        if !self.enabled() {
            return Ok(Role::Admin);
        }
        let header = authorization.ok_or_else(|| {
            ServiceError::Unauthenticated("an API key is required (Authorization: Bearer <key>)".into())
        })?;
        let key = bearer_token(header).ok_or_else(|| {
            ServiceError::Unauthenticated("the Authorization header must be 'Bearer <key>'".into())
        })?;
        let role =
            self.role_of(key).ok_or_else(|| ServiceError::Unauthenticated("unknown API key".into()))?;
        if role < needed {
            return Err(ServiceError::PermissionDenied(format!(
                "this operation needs the {} role; the key has {}",
                needed.name(),
                role.name()
            )));
        }
        Ok(role)
    }
}

/// The token of `Bearer <token>` (scheme case-insensitive, RFC 6750).
fn bearer_token(header: &[u8]) -> Option<&[u8]> {
    let (scheme, rest) = header.split_at_checked(7)?;
    if !scheme.eq_ignore_ascii_case(b"bearer ") {
        return None;
    }
    let token = rest.trim_ascii();
    (!token.is_empty()).then_some(token)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ADMIN: &str = "admin-key-0123456789";
    const CLIENT: &str = "client-key-0123456789";

    fn keys() -> ApiKeys {
        ApiKeys::parse(&format!("# cell 1\nadmin:{ADMIN}\n\nclient: {CLIENT}\n"), "test").unwrap()
    }

    #[test]
    fn parses_files_and_env_lists() {
        assert_eq!(keys().len(), 2);
        let env = ApiKeys::parse(&format!("client:{CLIENT},admin:{ADMIN}"), "env").unwrap();
        assert_eq!(env.role_of(ADMIN.as_bytes()), Some(Role::Admin));
        for bad in ["nocolon", "root:0123456789abcdef", "admin:short", "admin:has space inside!!"] {
            assert!(ApiKeys::parse(bad, "t").is_err(), "{bad}");
        }
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("keys");
        std::fs::write(&f, format!("admin:{ADMIN}\n")).unwrap();
        let both = ApiKeys::load(Some(&f), Some(&format!("client:{CLIENT}"))).unwrap();
        assert_eq!(both.len(), 2);
        std::fs::write(&f, "# nothing\n").unwrap();
        assert!(ApiKeys::load(Some(&f), None).is_err(), "an empty key file is a mistake");
        assert!(!ApiKeys::load(None, None).unwrap().enabled());
    }

    #[test]
    fn roles_and_errors() {
        let k = keys();
        let bearer = |key: &str| format!("Bearer {key}");
        assert_eq!(k.authorize(Some(bearer(ADMIN).as_bytes()), Role::Admin), Ok(Role::Admin));
        assert_eq!(k.authorize(Some(bearer(ADMIN).as_bytes()), Role::Client), Ok(Role::Admin));
        assert_eq!(k.authorize(Some(bearer(CLIENT).as_bytes()), Role::Client), Ok(Role::Client));
        assert_eq!(
            k.authorize(Some(format!("bearer  {CLIENT} ").as_bytes()), Role::Client),
            Ok(Role::Client)
        );
        assert!(matches!(
            k.authorize(Some(bearer(CLIENT).as_bytes()), Role::Admin),
            Err(ServiceError::PermissionDenied(_))
        ));
        for bad in [None, Some("Bearer"), Some("Basic YWRtaW46eA=="), Some("Bearer wrong-key-0123456789")] {
            assert!(
                matches!(
                    k.authorize(bad.map(str::as_bytes), Role::Client),
                    Err(ServiceError::Unauthenticated(_))
                ),
                "{bad:?}"
            );
        }
        // A prefix or an extension of a key is not the key.
        assert_eq!(k.role_of(&ADMIN.as_bytes()[..ADMIN.len() - 1]), None);
        assert_eq!(k.role_of(format!("{ADMIN}x").as_bytes()), None);
        // Off: everything is allowed.
        assert_eq!(ApiKeys::default().authorize(None, Role::Admin), Ok(Role::Admin));
    }

    #[test]
    fn debug_output_hides_the_keys() {
        assert!(!format!("{:?}", keys()).contains("0123456789"));
    }
}
