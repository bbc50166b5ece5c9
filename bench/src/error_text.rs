//! An error and its causes as one line of text, each cause once.
//!
//! Many library errors name their cause in their own message *and* return it as their
//! `source()` (`"cannot listen on ADDR: Cannot assign requested address (os error 99)"`, whose
//! source is that OS error), so printing the whole chain, as `{:#}` does, repeated the OS
//! error. The messages stay complete on their own (logs and the HTTP API print them with
//! `{}`); here a cause is added only when the text so far does not already hold it.

use std::error::Error;

/// `err`, then each cause in its source chain that the text so far does not contain,
/// joined by `": "`.
pub fn error_text(err: &(dyn Error + 'static)) -> String {
    let mut text = err.to_string();
    let mut cause = err.source();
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

    /// Names its cause in its message and returns it as its source.
    #[derive(Debug)]
    struct Repeats(&'static str, std::io::Error);

    impl std::fmt::Display for Repeats {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "cannot listen on {}: {}", self.0, self.1)
        }
    }

    impl Error for Repeats {
        fn source(&self) -> Option<&(dyn Error + 'static)> {
            Some(&self.1)
        }
    }

    fn os_error() -> std::io::Error {
        std::io::Error::new(std::io::ErrorKind::AddrNotAvailable, "no such address")
    }

    #[test]
    fn a_cause_already_in_the_message_is_printed_once() {
        let e = anyhow::Error::new(Repeats("192.0.2.1:1", os_error())).context("--socketcand");
        assert_eq!(
            error_text(e.as_ref()),
            "--socketcand: cannot listen on 192.0.2.1:1: no such address"
        );
    }

    #[test]
    fn a_cause_not_in_the_message_is_added() {
        let e = anyhow::Error::new(os_error()).context("cannot start the run");
        assert_eq!(
            error_text(e.as_ref()),
            "cannot start the run: no such address"
        );
    }
}
