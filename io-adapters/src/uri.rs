//! Transport URIs: which CAN port a bench port is, as the user writes it.
//!
//! | URI | transport |
//! |---|---|
//! | `virtual://` or `virtual://NODE` | the in-process virtual bus (node name optional) |
//! | `socketcan://IFACE` | Linux SocketCAN interface, e.g. `socketcan://vcan0` |
//! | `socketcand://HOST:PORT/BUS` | a remote socketcand server, e.g. `socketcand://10.0.0.2:29536/can0`; the port defaults to 29536 |

use std::fmt;
use std::str::FromStr;

use crate::candump::IFACE_MAX_LEN;

/// The socketcand server's well-known TCP port.
pub const SOCKETCAND_DEFAULT_PORT: u16 = 29536;

/// A parsed transport URI.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TransportUri {
    /// `virtual://[NODE]`: the in-process bus; `node` names the bench's node on it.
    Virtual {
        /// Node name, if given.
        node: Option<String>,
    },
    /// `socketcan://IFACE`.
    SocketCan {
        /// Interface name (at most 15 characters).
        interface: String,
    },
    /// `socketcand://HOST[:PORT]/BUS`.
    Socketcand {
        /// Host name or IP address (IPv6 in brackets).
        host: String,
        /// TCP port.
        port: u16,
        /// Bus name on the server (at most 16 characters, as socketcand allows).
        bus: String,
    },
}

/// What was wrong with a transport URI.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum UriError {
    /// No `://` in the URI.
    #[error("'{0}' is not a transport URI: expected SCHEME://..., e.g. socketcan://vcan0")]
    MissingScheme(String),
    /// A scheme other than `virtual`, `socketcan`, `socketcand`.
    #[error("unknown transport scheme '{0}': expected virtual, socketcan or socketcand")]
    UnknownScheme(String),
    /// `socketcan://` without an interface.
    #[error("socketcan:// needs an interface name, e.g. socketcan://vcan0")]
    MissingInterface,
    /// An interface or bus name that is too long or has characters SocketCAN does not allow.
    #[error("bad {what} name '{name}': {why}")]
    BadName {
        /// `interface`, `bus` or `node`.
        what: &'static str,
        /// The name as given.
        name: String,
        /// Why it is refused.
        why: &'static str,
    },
    /// `socketcand://` without a host.
    #[error("socketcand:// needs a host, e.g. socketcand://127.0.0.1:29536/can0")]
    MissingHost,
    /// A port that is not a number in 1..=65535.
    #[error("bad port '{0}': expected a number 1..65535")]
    BadPort(String),
    /// `socketcand://HOST:PORT` without `/BUS`.
    #[error("socketcand:// needs a bus name after the host, e.g. socketcand://{0}/can0")]
    MissingBus(String),
}

fn check_name(what: &'static str, name: &str, max_len: usize) -> Result<(), UriError> {
    let why = if name.is_empty() {
        Some("empty")
    } else if name.len() > max_len {
        Some(if max_len == IFACE_MAX_LEN {
            "longer than 15 characters"
        } else {
            "longer than 16 characters"
        })
    } else if !name
        .bytes()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, b'_' | b'-' | b'.'))
    {
        Some("only letters, digits, '_', '-' and '.' are allowed")
    } else {
        None
    };
    match why {
        Some(why) => Err(UriError::BadName {
            what,
            name: name.to_owned(),
            why,
        }),
        None => Ok(()),
    }
}

impl FromStr for TransportUri {
    type Err = UriError;

    fn from_str(s: &str) -> Result<Self, UriError> {
        let (scheme, rest) = s
            .split_once("://")
            .ok_or_else(|| UriError::MissingScheme(s.to_owned()))?;
        match scheme {
            "virtual" => {
                if rest.is_empty() {
                    Ok(TransportUri::Virtual { node: None })
                } else {
                    check_name("node", rest, 64)?;
                    Ok(TransportUri::Virtual {
                        node: Some(rest.to_owned()),
                    })
                }
            }
            "socketcan" => {
                let iface = rest.trim_end_matches('/');
                if iface.is_empty() {
                    return Err(UriError::MissingInterface);
                }
                check_name("interface", iface, IFACE_MAX_LEN)?;
                Ok(TransportUri::SocketCan {
                    interface: iface.to_owned(),
                })
            }
            "socketcand" => {
                let (authority, bus) = match rest.split_once('/') {
                    Some((a, b)) if !b.is_empty() => (a, b),
                    _ => {
                        let a = rest.split('/').next().unwrap_or("");
                        if a.is_empty() {
                            return Err(UriError::MissingHost);
                        }
                        return Err(UriError::MissingBus(a.to_owned()));
                    }
                };
                check_name("bus", bus, 16)?;
                let (host, port) = split_host_port(authority)?;
                Ok(TransportUri::Socketcand {
                    host,
                    port,
                    bus: bus.to_owned(),
                })
            }
            other => Err(UriError::UnknownScheme(other.to_owned())),
        }
    }
}

fn split_host_port(authority: &str) -> Result<(String, u16), UriError> {
    let (host, port) = if let Some(v6) = authority.strip_prefix('[') {
        let (h, after) = v6.split_once(']').ok_or(UriError::MissingHost)?;
        (h, after.strip_prefix(':'))
    } else {
        match authority.rsplit_once(':') {
            Some((h, p)) => (h, Some(p)),
            None => (authority, None),
        }
    };
    if host.is_empty() {
        return Err(UriError::MissingHost);
    }
    let port = match port {
        None => SOCKETCAND_DEFAULT_PORT,
        Some(p) => match p.parse::<u16>() {
            Ok(n) if n > 0 => n,
            _ => return Err(UriError::BadPort(p.to_owned())),
        },
    };
    Ok((host.to_owned(), port))
}

impl fmt::Display for TransportUri {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TransportUri::Virtual { node: None } => write!(f, "virtual://"),
            TransportUri::Virtual { node: Some(n) } => write!(f, "virtual://{n}"),
            TransportUri::SocketCan { interface } => write!(f, "socketcan://{interface}"),
            TransportUri::Socketcand { host, port, bus } if host.contains(':') => {
                write!(f, "socketcand://[{host}]:{port}/{bus}")
            }
            TransportUri::Socketcand { host, port, bus } => {
                write!(f, "socketcand://{host}:{port}/{bus}")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(s: &str) -> Result<TransportUri, UriError> {
        s.parse()
    }

    #[test]
    fn parses_every_scheme_and_round_trips() {
        assert_eq!(p("virtual://"), Ok(TransportUri::Virtual { node: None }));
        assert_eq!(
            p("socketcan://vcan0"),
            Ok(TransportUri::SocketCan {
                interface: "vcan0".into()
            })
        );
        let u = p("socketcand://10.0.0.2:29537/can1").unwrap();
        assert_eq!(
            u,
            TransportUri::Socketcand {
                host: "10.0.0.2".into(),
                port: 29537,
                bus: "can1".into()
            }
        );
        assert_eq!(p(&u.to_string()), Ok(u));
        let u = p("socketcand://[::1]/can0").unwrap();
        assert_eq!(
            u,
            TransportUri::Socketcand {
                host: "::1".into(),
                port: SOCKETCAND_DEFAULT_PORT,
                bus: "can0".into()
            }
        );
        assert_eq!(p(&u.to_string()), Ok(u));
    }

    #[test]
    fn errors_name_what_was_wrong() {
        assert!(matches!(p("vcan0"), Err(UriError::MissingScheme(_))));
        assert_eq!(p("can://x"), Err(UriError::UnknownScheme("can".into())));
        assert_eq!(p("socketcan://"), Err(UriError::MissingInterface));
        assert!(matches!(
            p("socketcan://averyveryverylongname"),
            Err(UriError::BadName {
                what: "interface",
                ..
            })
        ));
        assert_eq!(
            p("socketcand://h:0/can0"),
            Err(UriError::BadPort("0".into()))
        );
        assert_eq!(
            p("socketcand://h:x/can0"),
            Err(UriError::BadPort("x".into()))
        );
        assert_eq!(
            p("socketcand://h:1"),
            Err(UriError::MissingBus("h:1".into()))
        );
        assert_eq!(p("socketcand:///can0"), Err(UriError::MissingHost));
        let msg = p("socketcand://h:99999/can0").unwrap_err().to_string();
        assert!(msg.contains("99999"), "{msg}");
    }
}
