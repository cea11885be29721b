//! [`ServiceNames`]: the iceoryx2 services an endpoint name owns, and the rules a name must
//! follow.

use super::ShmError;

/// Prefix of every service name this module creates.
pub const SERVICE_PREFIX: &str = "maxent/";
/// Longest endpoint name accepted (iceoryx2 allows 255 bytes for the whole service name).
pub const MAX_NAME_LEN: usize = 200;

/// The iceoryx2 service names that endpoint `name` uses (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// `maxent/NAME/rpc`: the request-response service carrying the frames.
    pub rpc: String,
    /// `maxent/NAME/to-server`: event service the clients notify.
    pub to_server: String,
    /// `maxent/NAME/to-client`: event service the server notifies.
    pub to_client: String,
}

impl ServiceNames {
    /// Derives the service names of an endpoint, or says why `name` is not acceptable.
    pub fn new(name: &str) -> Result<Self, ShmError> {
        let invalid = |reason| {
            Err(ShmError::InvalidName {
                name: name.to_string(),
                reason,
            })
        };
        if name.is_empty() {
            return invalid("empty");
        }
        if name.len() > MAX_NAME_LEN {
            return invalid("longer than 200 bytes");
        }
        if !name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_./".contains(&b))
        {
            return invalid("only ASCII letters, digits and -_./ are allowed");
        }
        if name.starts_with('/') || name.ends_with('/') || name.contains("//") {
            return invalid("empty path segment");
        }
        Ok(Self {
            rpc: format!("{SERVICE_PREFIX}{name}/rpc"),
            to_server: format!("{SERVICE_PREFIX}{name}/to-server"),
            to_client: format!("{SERVICE_PREFIX}{name}/to-client"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_prefixed_and_validated() {
        let n = ServiceNames::new("replay/0").unwrap();
        assert_eq!(n.rpc, "maxent/replay/0/rpc");
        assert_eq!(n.to_server, "maxent/replay/0/to-server");
        assert_eq!(n.to_client, "maxent/replay/0/to-client");
        for bad in ["", "a b", "/a", "a/", "a//b", "ü", &"x".repeat(201)] {
            assert!(
                matches!(ServiceNames::new(bad), Err(ShmError::InvalidName { .. })),
                "{bad:?} accepted"
            );
        }
    }
}
