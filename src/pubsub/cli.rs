//! The Zenoh session's options (`--zenoh-*`), shared by `run`, `subscribe` and `call`.

use crate::console::NO_ZENOH;

/// How a Zenoh session joins the network (`run --zenoh`, `subscribe --zenoh`).
#[derive(clap::Args)]
pub struct ZenohSessionArgs {
    /// Zenoh: peer (talks to other peers directly, found by multicast scouting or
    /// --zenoh-connect, and to routers) or client (through the router or peer given by
    /// --zenoh-connect).
    #[arg(hide = NO_ZENOH, long = "zenoh-mode", value_enum, value_name = "MODE", default_value_t = crate::pubsub::Mode::Peer)]
    pub zenoh_mode: crate::pubsub::Mode,
    /// Zenoh: connect to this endpoint, tcp/HOST:PORT (retried until it answers, and again
    /// whenever the link is lost). Repeatable.
    #[arg(hide = NO_ZENOH, long = "zenoh-connect", value_name = "ENDPOINT")]
    pub zenoh_connect: Vec<String>,
    /// Zenoh: listen on this endpoint, tcp/HOST:PORT (a peer listens on a free port of every
    /// interface when none is given). Repeatable.
    #[arg(hide = NO_ZENOH, long = "zenoh-listen", value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// Zenoh: no multicast scouting (peers are found through --zenoh-connect only).
    #[arg(hide = NO_ZENOH, long = "zenoh-no-multicast")]
    pub zenoh_no_multicast: bool,
    /// Zenoh: the first chunk(s) of every key.
    #[arg(hide = NO_ZENOH, long = "zenoh-prefix", value_name = "PREFIX", default_value = crate::pubsub::DEFAULT_PREFIX)]
    pub zenoh_prefix: String,
}

impl ZenohSessionArgs {
    pub fn options(&self) -> Result<crate::pubsub::PubSubOptions, crate::pubsub::PubSubError> {
        if !cfg!(feature = "zenoh") {
            return Err(crate::pubsub::PubSubError::NotBuilt);
        }
        let options = crate::pubsub::PubSubOptions {
            mode: self.zenoh_mode,
            connect: self.zenoh_connect.clone(),
            listen: self.zenoh_listen.clone(),
            multicast_scouting: !self.zenoh_no_multicast,
            prefix: self.zenoh_prefix.clone(),
        };
        options.check()?;
        Ok(options)
    }
}

pub fn parse_key_id(text: &str) -> Result<String, String> {
    let plain = |c: char| c.is_ascii_alphanumeric() || c == '-' || c == '_';
    match (1..=64).contains(&text.len()) && text.chars().all(plain) {
        true => Ok(text.to_string()),
        false => Err(format!(
            "`{text}` is not an id (1 to 64 letters, digits, - and _)"
        )),
    }
}
