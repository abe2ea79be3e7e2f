//! The impairment beneath quinn: an `AsyncUdpSocket` that passes every
//! datagram through a [`super::Netem`] each way. (Skeleton.)
