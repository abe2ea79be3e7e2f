//! `netem-relay`: a UDP relay that impairs each direction. (Skeleton.)

fn main() {}
