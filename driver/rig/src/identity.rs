//! The identity a rig file expects of each node (`[drive.identity]`,
//! `[encoder.identity]`): the device type 0x1000 and the identity object 0x1018:01-03
//! (CiA 301), checked at start-up before anything is configured, so that a wrong node
//! id on a bus with another device is refused instead of configured.

/// What a node must report; a key left out is not checked.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ExpectedIdentity {
    /// Device type 0x1000 (`device_type`): bits 0-15 the device profile (402 for a
    /// drive, 406 for an encoder), bits 16-31 its additional information.
    pub device_type: Option<u32>,
    /// Vendor-ID 0x1018:01 (`vendor`), as CiA assigns it.
    pub vendor: Option<u32>,
    /// Product code 0x1018:02 (`product`).
    pub product: Option<u32>,
    /// Revision number 0x1018:03 (`revision`): bits 16-31 the major revision, 0-15
    /// the minor.
    pub revision: Option<u32>,
}

/// What a node reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FoundIdentity {
    /// Device type 0x1000.
    pub device_type: u32,
    /// Vendor-ID 0x1018:01.
    pub vendor: u32,
    /// Product code 0x1018:02.
    pub product: u32,
    /// Revision number 0x1018:03.
    pub revision: u32,
}

/// One value a node reported otherwise than the rig file expects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdentityDifference {
    /// The rig file's key (`product`).
    pub key: &'static str,
    /// The object (`0x1018:02 product code`).
    pub object: &'static str,
    /// The rig file's value.
    pub expected: u32,
    /// The node's.
    pub found: u32,
}

impl std::fmt::Display for IdentityDifference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} is {:#010x} where `{}` expects {:#010x}",
            self.object, self.found, self.key, self.expected
        )
    }
}

impl ExpectedIdentity {
    /// Whether any key is set.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    /// Every value `found` holds otherwise than expected, in the order device type,
    /// vendor, product, revision; none when it matches.
    pub fn differences(&self, found: &FoundIdentity) -> Vec<IdentityDifference> {
        [
            (
                self.device_type,
                found.device_type,
                "device_type",
                "0x1000 device type",
            ),
            (self.vendor, found.vendor, "vendor", "0x1018:01 vendor-ID"),
            (
                self.product,
                found.product,
                "product",
                "0x1018:02 product code",
            ),
            (
                self.revision,
                found.revision,
                "revision",
                "0x1018:03 revision number",
            ),
        ]
        .into_iter()
        .filter_map(|(want, found, key, object)| {
            let expected = want?;
            (expected != found).then_some(IdentityDifference {
                key,
                object,
                expected,
                found,
            })
        })
        .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_keys_written_are_compared() {
        let found = FoundIdentity {
            device_type: 0x0002_0192,
            vendor: 0x5EA0,
            product: 0x0402,
            revision: 0x0001_0000,
        };
        assert_eq!(ExpectedIdentity::default().differences(&found), []);
        let want = ExpectedIdentity {
            vendor: Some(0x5EA0),
            product: Some(0x0999),
            ..ExpectedIdentity::default()
        };
        let d = want.differences(&found);
        assert_eq!(d.len(), 1);
        assert_eq!(
            d[0].to_string(),
            "0x1018:02 product code is 0x00000402 where `product` expects 0x00000999"
        );
    }
}
