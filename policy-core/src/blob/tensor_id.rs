//! Tensor identities: the blob's name for every tensor a config can imply.

use core::fmt;

use crate::limits::{MAX_CONV_LAYERS, MAX_LAYERS};

/// A tensor's identity in the blob (`weights/README.md`, table of tensors).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct TensorId(pub u16);

impl TensorId {
    pub const SCORE_VECTORS: Self = Self(0x0001);
    pub const VALUE_WEIGHT: Self = Self(0x0002);
    pub const OUT_WEIGHT: Self = Self(0x0004);
    pub const OUT_BIAS: Self = Self(0x0005);
    pub const REDUCE_WEIGHT: Self = Self(0x0006);
    pub const REDUCE_BIAS: Self = Self(0x0007);
    pub const SAP_QUERY_WEIGHT: Self = Self(0x000A);
    pub const SAP_QUERY_BIAS: Self = Self(0x000B);
    pub const SAP_KEY_WEIGHT: Self = Self(0x000C);
    pub const SAP_KEY_BIAS: Self = Self(0x000D);
    pub const SAP_VALUE_WEIGHT: Self = Self(0x000E);
    pub const SAP_VALUE_BIAS: Self = Self(0x000F);
    pub const ODOM_WEIGHT: Self = Self(0x0010);
    pub const ODOM_BIAS: Self = Self(0x0011);
    pub const ACTION_EMBEDDING: Self = Self(0x0012);
    pub const GOAL_WEIGHT: Self = Self(0x0013);
    pub const GOAL_BIAS: Self = Self(0x0014);
    pub const POLICY_WEIGHT: Self = Self(0x0020);
    pub const POLICY_BIAS: Self = Self(0x0021);
    pub const AUX_WEIGHT: Self = Self(0x0022);
    pub const AUX_BIAS: Self = Self(0x0023);
    pub const VALUE_HEAD_WEIGHT: Self = Self(0x0024);
    pub const VALUE_HEAD_BIAS: Self = Self(0x0025);
    pub const ACTIONS: Self = Self(0x0026);

    /// The lidar encoder's conv `layer`: weight (c_out, c_in k), bias (1, c_out).
    pub const fn lidar_conv_weight(layer: usize) -> Self {
        Self(0x0040 + 2 * layer as u16)
    }
    pub const fn lidar_conv_bias(layer: usize) -> Self {
        Self(0x0041 + 2 * layer as u16)
    }

    /// The conv layer of a lidar encoder tensor.
    pub const fn lidar_layer(self) -> Option<usize> {
        self.layer_of_block(0x0040, 2, MAX_CONV_LAYERS)
    }

    /// The layer a per-layer tensor (GRU, lidar conv) belongs to.
    pub const fn layer(self) -> Option<usize> {
        match self.gru_layer() {
            Some(l) => Some(l),
            None => self.lidar_layer(),
        }
    }

    pub const fn gru_w_ih(layer: usize) -> Self {
        Self(0x0100 + 4 * layer as u16)
    }
    pub const fn gru_w_hh(layer: usize) -> Self {
        Self(0x0101 + 4 * layer as u16)
    }
    pub const fn gru_b_ih(layer: usize) -> Self {
        Self(0x0102 + 4 * layer as u16)
    }
    pub const fn gru_b_hh(layer: usize) -> Self {
        Self(0x0103 + 4 * layer as u16)
    }

    /// The GRU layer of a GRU tensor.
    pub const fn gru_layer(self) -> Option<usize> {
        self.layer_of_block(0x0100, 4, MAX_LAYERS)
    }

    /// The layer of an id in a block of `layers` layers from `base`, `per_layer` ids each.
    const fn layer_of_block(self, base: u16, per_layer: u16, layers: usize) -> Option<usize> {
        if self.0 >= base && self.0 < base + per_layer * layers as u16 {
            Some(((self.0 - base) / per_layer) as usize)
        } else {
            None
        }
    }

    /// The tensor's name in `weights/README.md` (GRU names without their layer).
    pub const fn name(self) -> &'static str {
        if self.gru_layer().is_some() {
            return match self.0 % 4 {
                0 => "gru.w_ih",
                1 => "gru.w_hh",
                2 => "gru.b_ih",
                _ => "gru.b_hh",
            };
        }
        if self.lidar_layer().is_some() {
            return if self.0.is_multiple_of(2) {
                "lidar.conv_weight"
            } else {
                "lidar.conv_bias"
            };
        }
        match self.0 {
            0x0001 => "proj.score_vectors",
            0x0002 => "proj.value_weight",
            0x0004 => "proj.out_weight",
            0x0005 => "proj.out_bias",
            0x0006 => "proj.reduce_weight",
            0x0007 => "proj.reduce_bias",
            0x000A => "sap.query_weight",
            0x000B => "sap.query_bias",
            0x000C => "sap.key_weight",
            0x000D => "sap.key_bias",
            0x000E => "sap.value_weight",
            0x000F => "sap.value_bias",
            0x0010 => "odom.weight",
            0x0011 => "odom.bias",
            0x0012 => "action.embedding",
            0x0013 => "goal.weight",
            0x0014 => "goal.bias",
            0x0020 => "policy.weight",
            0x0021 => "policy.bias",
            0x0022 => "aux.weight",
            0x0023 => "aux.bias",
            0x0024 => "value.weight",
            0x0025 => "value.bias",
            0x0026 => "actions",
            _ => "unknown",
        }
    }
}

impl fmt::Display for TensorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.layer() {
            Some(layer) => write!(f, "`{}` of layer {layer} ({:#06x})", self.name(), self.0),
            None => write!(f, "`{}` ({:#06x})", self.name(), self.0),
        }
    }
}
