//! Prints `docs/network.md` from the project DBC:
//! `cargo run -p io-adapters --example network_doc > docs/network.md`.

use io_adapters::dbc::{doc::network_markdown, Network};

fn main() -> Result<(), io_adapters::dbc::DbcError> {
    let network = Network::minibus()?;
    print!("{}", network_markdown(&network));
    Ok(())
}
