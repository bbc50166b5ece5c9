//! The minibus plant model and the fixed-step executive. No I/O: no sockets, files, tokio or
//! iceoryx2.

pub mod executive;
