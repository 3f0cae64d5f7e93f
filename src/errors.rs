//! Error messages as users read them: an error and its causes on one line, each cause only
//! once (our errors often already quote their cause, which printing the chain would repeat);
//! and how a command ended, as its exit status tells a script.

use std::error::Error;
use std::process::ExitCode;

/// How a command ended (docs/robustness.md): its exit status is 0, 1, 2 or 3 in this order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// It did all it was asked.
    Done,
    /// An error: nothing, or nothing more, was done.
    Failed,
    /// The command line asked for something that cannot be (as clap's own errors).
    Usage,
    /// It did its work, but something was lost or damaged on the way (said in its report).
    DoneWithLosses,
}

impl Outcome {
    /// `DoneWithLosses` when something was lost, else `Done`.
    pub fn done(lost: bool) -> Outcome {
        match lost {
            true => Outcome::DoneWithLosses,
            false => Outcome::Done,
        }
    }
}

impl From<Outcome> for ExitCode {
    fn from(outcome: Outcome) -> ExitCode {
        ExitCode::from(match outcome {
            Outcome::Done => 0,
            Outcome::Failed => 1,
            Outcome::Usage => 2,
            Outcome::DoneWithLosses => 3,
        })
    }
}

/// `error: cause: deeper cause`, leaving out causes the text already says.
pub fn full_message(error: &dyn Error) -> String {
    let mut text = error.to_string();
    let mut cause = error.source();
    while let Some(c) = cause {
        let said = c.to_string();
        if !text.contains(&said) {
            text.push_str(": ");
            text.push_str(&said);
        }
        cause = c.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("x.mcap: {0}")]
    struct Quoting(#[source] std::io::Error);

    #[derive(Debug, thiserror::Error)]
    #[error("x.mcap: writing failed")]
    struct Hiding(#[source] std::io::Error);

    #[test]
    fn a_cause_the_message_quotes_is_not_repeated() {
        let e = Quoting(std::io::Error::other("No space left on device"));
        assert_eq!(full_message(&e), "x.mcap: No space left on device");
    }

    #[test]
    fn a_cause_the_message_does_not_say_is_appended() {
        let e = Hiding(std::io::Error::other("No space left on device"));
        assert_eq!(
            full_message(&e),
            "x.mcap: writing failed: No space left on device"
        );
    }
}
