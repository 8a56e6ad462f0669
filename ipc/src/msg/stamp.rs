//! The stamp carried by every streamed sample.

use iceoryx2::prelude::ZeroCopySend;

/// Sequence number and times of one sample. The sending port fills it in
/// ([`crate::port::Sender::send`]), so a reader can detect gaps and measure latency.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("sandcell/Stamp")]
pub struct Stamp {
    /// Per-publisher sequence number, starting at 1 and incremented by one for every sample
    /// sent; a reader seeing `seq` jump by more than one has lost samples. 0 = never sent.
    pub seq: u64,
    /// Cell time of the sample in ns (monotonic clock in realtime mode, the simulator's clock in
    /// lockstep mode; see [`crate::runtime::CellClock`]).
    pub cell_time_ns: u64,
    /// `CLOCK_MONOTONIC` of the sending host when the sample was published, in ns. Used only to
    /// measure transport latency on one host; never for control.
    pub publish_mono_ns: u64,
}

/// A message that starts with a [`Stamp`].
pub trait Stamped {
    /// The stamp.
    fn stamp(&self) -> &Stamp;
    /// The stamp, for the sending port to fill in.
    fn stamp_mut(&mut self) -> &mut Stamp;
}

/// Implements [`Stamped`] for message types whose field `stamp` is a [`Stamp`].
macro_rules! impl_stamped {
    ($($ty:ty),+ $(,)?) => {
        $(
            impl $crate::msg::Stamped for $ty {
                fn stamp(&self) -> &$crate::msg::Stamp {
                    &self.stamp
                }
                fn stamp_mut(&mut self) -> &mut $crate::msg::Stamp {
                    &mut self.stamp
                }
            }
        )+
    };
}

pub(crate) use impl_stamped;
