//! Enumerations that cross a process boundary.
//!
//! A Rust `enum` read from shared memory with an unknown discriminant is undefined behaviour, and
//! a sample may come from a process built from another version of this crate. So every message
//! stores an enumeration as its `u32` code, and readers decode it with `from_code`, which turns an
//! unknown value into `None` instead of trusting it.

/// Defines a `#[repr(u32)]` enumeration with stable wire codes, `code()`, `from_code()` and a
/// `snake_case` `name()` for logs and introspection.
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $( $(#[$vmeta:meta])* $variant:ident = $code:literal => $text:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $( $(#[$vmeta])* $variant = $code ),+
        }

        impl $name {
            /// Every variant, in code order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The code stored on the wire.
            pub const fn code(self) -> u32 {
                self as u32
            }

            /// Decodes a wire code; `None` for a code this build does not know.
            pub const fn from_code(code: u32) -> Option<Self> {
                match code {
                    $( $code => Some(Self::$variant), )+
                    _ => None,
                }
            }

            /// A `snake_case` name for logs, the journal and the introspection tool.
            pub const fn name(self) -> &'static str {
                match self {
                    $( Self::$variant => $text, )+
                }
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

pub(crate) use wire_enum;
