//! Opening a Zenoh session from kinectd's options: mode, endpoints and scouting set in
//! Zenoh's own configuration, everything else Zenoh's defaults (a connect endpoint is retried
//! for as long as the session lives, so a host that comes up later, or a link restored, is
//! joined again without kinectd doing anything).

use zenoh::Wait;

use crate::pubsub::{PubSubError, PubSubOptions};

/// Opens a session as `options` say (checked first).
pub fn open(options: &PubSubOptions) -> Result<zenoh::Session, PubSubError> {
    options.check()?;
    let mut config = zenoh::Config::default();
    let set = |config: &mut zenoh::Config, key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| PubSubError::Open(format!("{key} = {value}: {e}")))
    };
    set(&mut config, "mode", json_string(options.mode.name()))?;
    if !options.connect.is_empty() {
        set(
            &mut config,
            "connect/endpoints",
            json_list(&options.connect),
        )?;
    }
    if !options.listen.is_empty() {
        set(&mut config, "listen/endpoints", json_list(&options.listen))?;
    }
    set(
        &mut config,
        "scouting/multicast/enabled",
        options.multicast_scouting.to_string(),
    )?;
    zenoh::open(config)
        .wait()
        .map_err(|e| PubSubError::Open(e.to_string()))
}

fn json_string(text: &str) -> String {
    serde_json::Value::from(text).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}
