//! The hybrid control unit (HCU): the reference controller. Its decisions are the pure
//! [`strategy::reference_strategy`]; the CAN node around it comes with the network.

pub mod strategy;
