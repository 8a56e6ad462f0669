//! Fixed-capacity UTF-8 text for messages (service names, error messages).

use iceoryx2::prelude::ZeroCopySend;

macro_rules! fixed_text {
    ($(#[$meta:meta])* $name:ident, $cap:literal, $type_name:literal) => {
        $(#[$meta])*
        ///
        /// Holds at most
        #[doc = concat!(stringify!($cap))]
        /// bytes of UTF-8; longer text is cut at a character boundary and ends in `…`.
        #[repr(C)]
        #[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
        #[type_name($type_name)]
        pub struct $name {
            /// Number of valid bytes in `bytes`.
            len: u32,
            /// UTF-8 text, zero-filled after `len`.
            bytes: [u8; $cap],
        }

        impl $name {
            /// Capacity in bytes.
            pub const CAPACITY: usize = $cap;

            /// Empty text.
            pub const fn empty() -> Self {
                Self { len: 0, bytes: [0; $cap] }
            }

            /// Copies `text`, cutting it at a character boundary (ending in `…`) when it is
            /// longer than the capacity.
            pub fn new(text: &str) -> Self {
                let mut out = Self::empty();
                let fitted = fit(text, $cap);
                out.bytes[..fitted.len()].copy_from_slice(fitted.as_bytes());
                let mut len = fitted.len();
                if fitted.len() < text.len() {
                    const ELLIPSIS: &str = "…";
                    let mut cut = fit(text, $cap - ELLIPSIS.len()).len();
                    while !text.is_char_boundary(cut) {
                        cut -= 1;
                    }
                    out.bytes = [0; $cap];
                    out.bytes[..cut].copy_from_slice(&text.as_bytes()[..cut]);
                    out.bytes[cut..cut + ELLIPSIS.len()].copy_from_slice(ELLIPSIS.as_bytes());
                    len = cut + ELLIPSIS.len();
                }
                out.len = len as u32;
                out
            }

            /// The text. Bytes that are not valid UTF-8 (from a foreign writer) end it early.
            pub fn as_str(&self) -> &str {
                let len = (self.len as usize).min($cap);
                match core::str::from_utf8(&self.bytes[..len]) {
                    Ok(text) => text,
                    Err(error) => {
                        // Valid up to `valid_up_to` by the contract of `Utf8Error`.
                        core::str::from_utf8(&self.bytes[..error.valid_up_to()]).unwrap_or("")
                    }
                }
            }

            /// True when the text is empty.
            pub fn is_empty(&self) -> bool {
                self.as_str().is_empty()
            }
        }

        impl Default for $name {
            fn default() -> Self {
                Self::empty()
            }
        }

        impl core::fmt::Debug for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                core::fmt::Debug::fmt(self.as_str(), f)
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl From<&str> for $name {
            fn from(text: &str) -> Self {
                Self::new(text)
            }
        }
    };
}

/// The longest prefix of `text` that fits into `cap` bytes and ends on a character boundary.
fn fit(text: &str, cap: usize) -> &str {
    if text.len() <= cap {
        return text;
    }
    let mut cut = cap;
    while !text.is_char_boundary(cut) {
        cut -= 1;
    }
    &text[..cut]
}

fixed_text!(
    /// A short name: a service or node name.
    ShortText,
    32,
    "sandcell/ShortText"
);
fixed_text!(
    /// A message for a person: why a request failed, why the cell faulted.
    MessageText,
    256,
    "sandcell/MessageText"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_short_text() {
        assert_eq!(ShortText::new("controller").as_str(), "controller");
        assert!(ShortText::empty().is_empty());
    }

    #[test]
    fn cuts_long_text_at_a_char_boundary_with_an_ellipsis() {
        let long = "é".repeat(40); // 80 bytes
        let text = ShortText::new(&long);
        assert!(text.as_str().len() <= ShortText::CAPACITY);
        assert!(text.as_str().ends_with('…'));
        assert!(text.as_str().starts_with("éé"));
    }

    #[test]
    fn reads_foreign_invalid_utf8_up_to_the_first_bad_byte() {
        let mut text = ShortText::new("abc");
        text.bytes[1] = 0xff;
        assert_eq!(text.as_str(), "a");
        text.len = 1000;
        assert_eq!(text.as_str(), "a");
    }
}
