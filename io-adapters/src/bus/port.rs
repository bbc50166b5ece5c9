//! A virtual-bus node seen through the [`Transport`] trait.

use std::cell::RefCell;
use std::rc::Rc;

use super::{BusError, NodeId, VirtualBus};
use crate::frame::CanFrame;
use crate::transport::{TimestampedFrame, Transport, TransportError};

/// A virtual bus shared by the ports of one (single-threaded) tick.
pub type SharedBus = Rc<RefCell<VirtualBus>>;

/// One node of a [`VirtualBus`] as a [`Transport`]: what the gateway uses for `virtual://`.
#[derive(Debug, Clone)]
pub struct VirtualPort {
    bus: SharedBus,
    node: NodeId,
}

impl VirtualPort {
    /// Attaches a node called `name` to `bus` and returns its port (set-up only).
    pub fn attach(bus: &SharedBus, name: &str) -> Result<VirtualPort, BusError> {
        let node = bus.borrow_mut().attach(name)?;
        Ok(VirtualPort {
            bus: Rc::clone(bus),
            node,
        })
    }

    /// The node behind this port.
    pub fn node(&self) -> NodeId {
        self.node
    }
}

impl From<BusError> for TransportError {
    fn from(e: BusError) -> Self {
        match e {
            BusError::TxQueueFull(_) => TransportError::TxQueueFull,
            BusError::BusOff(_) => TransportError::BusOff,
            BusError::InvalidFrame(why) => TransportError::InvalidFrame(why),
            BusError::UnknownNode(_) | BusError::TooManyNodes { .. } | BusError::DuplicateNode => {
                TransportError::Closed
            }
        }
    }
}

impl Transport for VirtualPort {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        Ok(self.bus.borrow_mut().queue(self.node, frame)?)
    }

    fn try_recv(&mut self) -> Result<Option<TimestampedFrame>, TransportError> {
        Ok(self.bus.borrow_mut().receive(self.node)?)
    }
}
