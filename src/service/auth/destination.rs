//! Where webhooks may go: `http`/`https` URLs whose every address is public, unless the
//! operator allowed the destination (`--webhook-allow`). The guard against server-side
//! request forgery: a client must not make the service call its own loopback, the cloud
//! metadata address (link-local) or the hospital's private network.

use std::net::{IpAddr, SocketAddr};

use ipnet::IpNet;
use url::Url;

/// Why a callback URL is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DestinationError {
    #[error("callback_url is not a valid absolute URL: {0}")]
    BadUrl(String),
    #[error("callback_url must be http or https, not `{0}`")]
    Scheme(String),
    #[error("callback_url must not carry a user name or password")]
    Credentials,
    #[error("callback_url is longer than 2048 characters")]
    TooLong,
    #[error("the host of callback_url does not resolve: {0}")]
    Unresolvable(String),
    #[error(
        "callback_url resolves to {0}, a loopback, link-local or private address; the operator \
         must allow it with --webhook-allow"
    )]
    Refused(IpAddr),
}

/// Destinations the operator allows despite being non-public: networks (`10.0.0.0/8`,
/// `127.0.0.1`) and exact host names.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct AllowList {
    nets: Vec<IpNet>,
    hosts: Vec<String>,
}

impl AllowList {
    /// From `--webhook-allow` entries: a CIDR, an IP address or a host name each.
    pub fn parse<S: AsRef<str>>(entries: &[S]) -> Result<AllowList, String> {
        let mut out = AllowList::default();
        for e in entries
            .iter()
            .map(|e| e.as_ref().trim())
            .filter(|e| !e.is_empty())
        {
            if let Ok(net) = e.parse::<IpNet>() {
                out.nets.push(net);
            } else if let Ok(ip) = e.parse::<IpAddr>() {
                out.nets.push(IpNet::from(ip));
            } else if e
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'.')
            {
                out.hosts.push(e.to_ascii_lowercase());
            } else {
                return Err(format!(
                    "--webhook-allow entry `{e}` is neither a network, an address nor a host name"
                ));
            }
        }
        Ok(out)
    }

    fn allows_ip(&self, ip: IpAddr) -> bool {
        let ip = canonical(ip);
        self.nets.iter().any(|n| n.contains(&ip))
    }

    fn allows_host(&self, host: &str) -> bool {
        self.hosts.iter().any(|h| h.eq_ignore_ascii_case(host))
    }

    /// Whether the service may connect to `ip` (public, or allowed).
    pub fn permits(&self, ip: IpAddr) -> bool {
        is_public(ip) || self.allows_ip(ip)
    }
}

/// An IPv4-mapped IPv6 address as the IPv4 address it is.
fn canonical(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V6(v6) => v6.to_ipv4_mapped().map_or(ip, IpAddr::V4),
        v4 => v4,
    }
}

/// Not loopback, link-local, private, shared (CGNAT), unspecified, broadcast, multicast or
/// reserved: an address on the public internet.
pub fn is_public(ip: IpAddr) -> bool {
    match canonical(ip) {
        IpAddr::V4(a) => {
            let [o0, o1, ..] = a.octets();
            !(a.is_loopback()
                || a.is_private()
                || a.is_link_local()
                || a.is_unspecified()
                || a.is_broadcast()
                || a.is_multicast()
                || a.is_documentation()
                || o0 == 0
                || (o0 == 100 && (64..128).contains(&o1))
                || o0 >= 240)
        }
        IpAddr::V6(a) => {
            let s0 = a.segments()[0];
            !(a.is_loopback()
                || a.is_unspecified()
                || a.is_multicast()
                || (s0 & 0xfe00) == 0xfc00 // unique local
                || (s0 & 0xffc0) == 0xfe80 // link-local
                || (s0 & 0xffc0) == 0xfec0) // site-local (deprecated)
        }
    }
}

/// Parses a callback URL and checks its form (scheme, no credentials, length).
pub fn parse_url(s: &str) -> Result<Url, DestinationError> {
    // Characters, as the document's `maxLength` counts them.
    if s.chars().count() > 2048 {
        return Err(DestinationError::TooLong);
    }
    let url = Url::parse(s).map_err(|e| DestinationError::BadUrl(e.to_string()))?;
    if !matches!(url.scheme(), "http" | "https") {
        return Err(DestinationError::Scheme(url.scheme().to_string()));
    }
    if !url.username().is_empty() || url.password().is_some() {
        return Err(DestinationError::Credentials);
    }
    if url.host_str().is_none_or(str::is_empty) {
        return Err(DestinationError::BadUrl("no host".into()));
    }
    Ok(url)
}

/// Resolves the URL's host and checks every address: all must be permitted (a name that
/// resolves to one public and one private address is refused, so DNS cannot mix them).
pub async fn resolve(url: &Url, allow: &AllowList) -> Result<Vec<SocketAddr>, DestinationError> {
    let host = url
        .host_str()
        .ok_or_else(|| DestinationError::BadUrl("no host".into()))?;
    let port = url.port_or_known_default().unwrap_or(80);
    // IPv6 literals come bracketed from `host_str`.
    let bare = host.trim_start_matches('[').trim_end_matches(']');
    let addrs: Vec<SocketAddr> = match bare.parse::<IpAddr>() {
        Ok(ip) => vec![SocketAddr::new(ip, port)],
        Err(_) => tokio::net::lookup_host((bare, port))
            .await
            .map_err(|_| DestinationError::Unresolvable(bare.to_string()))?
            .collect(),
    };
    if addrs.is_empty() {
        return Err(DestinationError::Unresolvable(bare.to_string()));
    }
    if allow.allows_host(bare) {
        return Ok(addrs);
    }
    match addrs.iter().find(|a| !allow.permits(a.ip())) {
        Some(a) => Err(DestinationError::Refused(a.ip())),
        None => Ok(addrs),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(s: &str) -> IpAddr {
        s.parse().unwrap()
    }

    #[test]
    fn private_loopback_and_link_local_are_not_public() {
        for s in [
            "127.0.0.1",
            "10.1.2.3",
            "172.16.0.1",
            "192.168.1.1",
            "169.254.169.254",
            "100.64.0.1",
            "0.0.0.0",
            "::1",
            "fe80::1",
            "fd00::1",
            "::ffff:127.0.0.1",
            "::ffff:10.0.0.1",
        ] {
            assert!(!is_public(ip(s)), "{s}");
        }
        for s in ["8.8.8.8", "151.101.1.1", "2606:4700::1111"] {
            assert!(is_public(ip(s)), "{s}");
        }
    }

    #[test]
    fn allow_list_takes_networks_addresses_and_hosts() {
        let a = AllowList::parse(&["127.0.0.1", "10.0.0.0/8", "Receiver.internal"]).unwrap();
        assert!(a.permits(ip("127.0.0.1")));
        assert!(!a.permits(ip("127.0.0.2")));
        assert!(a.permits(ip("10.9.8.7")));
        assert!(a.permits(ip("::ffff:10.9.8.7")));
        assert!(!a.permits(ip("192.168.0.1")));
        assert!(a.allows_host("receiver.INTERNAL"));
        assert!(AllowList::parse(&["not a host!"]).is_err());
    }

    #[test]
    fn urls_must_be_http_without_credentials() {
        assert!(parse_url("http://example.org/hook").is_ok());
        // The sender speaks TLS (rustls): https is a destination like http.
        assert!(parse_url("https://example.org/hook").is_ok());
        assert_eq!(
            parse_url("ftp://example.org/").unwrap_err(),
            DestinationError::Scheme("ftp".into())
        );
        assert_eq!(
            parse_url("http://u:p@example.org/").unwrap_err(),
            DestinationError::Credentials
        );
        assert!(parse_url("not a url").is_err());
        assert!(parse_url(&format!("http://e.org/{}", "a".repeat(3000))).is_err());
    }

    #[tokio::test]
    async fn literal_private_addresses_are_refused_unless_allowed() {
        let url = parse_url("http://127.0.0.1:9/x").unwrap();
        assert_eq!(
            resolve(&url, &AllowList::default()).await.unwrap_err(),
            DestinationError::Refused(ip("127.0.0.1"))
        );
        let allow = AllowList::parse(&["127.0.0.1"]).unwrap();
        assert_eq!(resolve(&url, &allow).await.unwrap().len(), 1);
        let url = parse_url("http://[::1]:9/x").unwrap();
        assert!(resolve(&url, &allow).await.is_err());
        let url = parse_url("http://localhost:9/x").unwrap();
        assert!(resolve(&url, &AllowList::default()).await.is_err());
    }
}
