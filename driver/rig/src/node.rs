//! The rig's two CANopen slaves, and data kept per slave.

use std::fmt;
use std::ops::{Index, IndexMut};

/// Which of the rig's slaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NodeRole {
    /// The drive (CiA 402).
    Drive,
    /// The handle encoder (CiA 406).
    Encoder,
}

impl NodeRole {
    /// Both, drive first.
    pub const ALL: [NodeRole; 2] = [NodeRole::Drive, NodeRole::Encoder];

    /// `drive` or `encoder`, as in logs, the dashboard and the simulator's fault syntax.
    pub fn name(self) -> &'static str {
        match self {
            NodeRole::Drive => "drive",
            NodeRole::Encoder => "encoder",
        }
    }
}

impl fmt::Display for NodeRole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One `T` for each slave of the rig.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PerNode<T> {
    /// The drive's.
    pub drive: T,
    /// The encoder's.
    pub encoder: T,
}

impl<T> PerNode<T> {
    /// The same value for both.
    pub fn both(v: T) -> Self
    where
        T: Clone,
    {
        Self {
            drive: v.clone(),
            encoder: v,
        }
    }

    /// Each value through `f`.
    pub fn map<U>(self, mut f: impl FnMut(T) -> U) -> PerNode<U> {
        PerNode {
            drive: f(self.drive),
            encoder: f(self.encoder),
        }
    }
}

impl<T> Index<NodeRole> for PerNode<T> {
    type Output = T;
    fn index(&self, role: NodeRole) -> &T {
        match role {
            NodeRole::Drive => &self.drive,
            NodeRole::Encoder => &self.encoder,
        }
    }
}

impl<T> IndexMut<NodeRole> for PerNode<T> {
    fn index_mut(&mut self, role: NodeRole) -> &mut T {
        match role {
            NodeRole::Drive => &mut self.drive,
            NodeRole::Encoder => &mut self.encoder,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indexes_by_role() {
        let mut p = PerNode::both(0u32);
        p[NodeRole::Encoder] += 2;
        assert_eq!((p.drive, p.encoder), (0, 2));
        assert_eq!(p.map(|x| x * 10)[NodeRole::Encoder], 20);
    }
}
