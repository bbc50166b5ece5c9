//! The hybrid control unit (HCU): the reference controller. Its decisions are the pure
//! [`strategy::reference_strategy`]; [`node::HcuNode`] is the CAN node around it.

pub mod node;
pub mod strategy;
