//! API keys and what they allow (SPEC 3): scopes, the principal a request acts as, key
//! generation and hashing. The HTTP side (401/403, the tenant extractor) lives in
//! `api/middleware.rs` and `api/tenant.rs`; the rows in `store/keys.rs`.

pub mod destination;

use sha2::{Digest, Sha256};

/// What a key may do. Each level includes the ones below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Scope {
    /// GET every resource of the tenant.
    Read,
    /// Also upload, preprocess, train, fit, sample, import, cancel and delete.
    Write,
    /// Also manage keys, the webhook secret, and read the audit log.
    Admin,
}

impl Scope {
    pub const ALL: [Scope; 3] = [Scope::Read, Scope::Write, Scope::Admin];

    pub fn as_str(self) -> &'static str {
        match self {
            Scope::Read => "read",
            Scope::Write => "write",
            Scope::Admin => "admin",
        }
    }

    pub fn parse(s: &str) -> Option<Scope> {
        Scope::ALL.into_iter().find(|x| x.as_str() == s)
    }
}

/// A key's scopes: always closed downwards (`admin` brings `write` and `read`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Scopes(Vec<Scope>);

impl Scopes {
    /// Every scope (the keyless loopback mode).
    pub fn all() -> Scopes {
        Scopes(Scope::ALL.to_vec())
    }

    /// From a comma-separated list (`read,write`); the highest scope named decides, so
    /// `write` alone means `read,write`. Unknown or empty lists are refused with the reason.
    pub fn parse(list: &str) -> Result<Scopes, String> {
        let mut top = None;
        for part in list.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let s = Scope::parse(part).ok_or_else(|| {
                format!("unknown scope `{part}`: scopes are read, write and admin")
            })?;
            top = top.max(Some(s));
        }
        let top = top.ok_or("at least one scope is needed: read, write or admin")?;
        Ok(Scopes(
            Scope::ALL.into_iter().filter(|s| *s <= top).collect(),
        ))
    }

    pub fn allows(&self, s: Scope) -> bool {
        self.0.contains(&s)
    }

    /// Names in ascending order.
    pub fn names(&self) -> Vec<&'static str> {
        self.0.iter().map(|s| s.as_str()).collect()
    }

    /// The stored form: `read,write`.
    pub fn to_list(&self) -> String {
        self.names().join(",")
    }
}

/// Who a request acts as: the key's tenant and scopes, resolved by the middleware and read
/// by the tenant extractor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    pub tenant: String,
    /// `None` only in the keyless loopback mode (no key exists and none is required).
    pub key_id: Option<String>,
    pub scopes: Scopes,
}

/// The prefix every key starts with, so a leaked key is recognisable by secret scanners.
pub const KEY_PREFIX: &str = "assk_";

/// A new key: the secret (shown once) and its hash (stored).
pub struct NewKey {
    pub secret: String,
    pub hash: String,
}

/// 256 random bits from the operating system, hex-encoded after `KEY_PREFIX`.
pub fn generate_key() -> Result<NewKey, getrandom::Error> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes)?;
    let secret = format!("{KEY_PREFIX}{}", hex(&bytes));
    let hash = hash_key(&secret);
    Ok(NewKey { secret, hash })
}

/// The stored form of a key. A plain SHA-256 suffices because keys are 256-bit random: there
/// is no dictionary to try, so a slow password hash would only cost time on every request.
pub fn hash_key(secret: &str) -> String {
    hex(&Sha256::digest(secret.as_bytes()))
}

/// A fresh webhook signing secret (256 random bits, hex).
pub fn generate_secret() -> Result<String, getrandom::Error> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes)?;
    Ok(format!("whsec_{}", hex(&bytes)))
}

pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Equality whose time does not depend on where the inputs differ (only on their lengths,
/// which are public: hashes are always 64 hex digits). No crate in the tree offers it, and it
/// is a handful of lines.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let diff = a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y));
    std::hint::black_box(diff) == 0
}

/// Whether `secret` is shaped like a key this service issues (cheap check before a lookup).
pub fn looks_like_key(secret: &str) -> bool {
    secret.len() == KEY_PREFIX.len() + 64
        && secret.starts_with(KEY_PREFIX)
        && secret[KEY_PREFIX.len()..]
            .bytes()
            .all(|b| b.is_ascii_hexdigit())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scopes_close_downwards_and_refuse_unknown_names() {
        assert_eq!(Scopes::parse("write").unwrap().to_list(), "read,write");
        assert_eq!(
            Scopes::parse("read, admin").unwrap().to_list(),
            "read,write,admin"
        );
        assert_eq!(Scopes::parse("read").unwrap().to_list(), "read");
        assert!(Scopes::parse("").is_err());
        assert!(Scopes::parse("read,root").unwrap_err().contains("root"));
        let r = Scopes::parse("read").unwrap();
        assert!(r.allows(Scope::Read) && !r.allows(Scope::Write));
    }

    #[test]
    fn keys_are_random_prefixed_and_hashed() {
        let a = generate_key().unwrap();
        let b = generate_key().unwrap();
        assert_ne!(a.secret, b.secret);
        assert!(looks_like_key(&a.secret), "{}", a.secret);
        assert_eq!(a.hash, hash_key(&a.secret));
        assert_eq!(a.hash.len(), 64);
        assert!(!a.hash.contains(&a.secret[KEY_PREFIX.len()..]));
        assert!(!looks_like_key("assk_short"));
    }

    #[test]
    fn constant_time_eq_is_equality() {
        assert!(constant_time_eq(b"abc", b"abc"));
        assert!(!constant_time_eq(b"abc", b"abd"));
        assert!(!constant_time_eq(b"abc", b"abcd"));
        assert!(constant_time_eq(b"", b""));
    }
}
