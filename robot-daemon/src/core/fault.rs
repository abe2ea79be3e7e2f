//! Why a base cannot be trusted to move, as its backend reports it to the
//! supervisor ([`super::supervisor::Sensors::fault`]). Plain data: the
//! backend decides (its bus watchdog, its decoders), the supervisor brakes
//! and tells the operator.

use std::fmt;

/// One module of the base, as the CAN frame map names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum BaseModule {
    /// Both motor drives and their encoders.
    Drive,
    /// The sonar ring.
    Sonar,
    /// Gyro and compass.
    Imu,
    /// The collision perception sensors.
    Bumper,
}

impl BaseModule {
    /// Every module, in the order the watchdog reports them.
    pub const ALL: [BaseModule; 4] = [
        BaseModule::Drive,
        BaseModule::Sonar,
        BaseModule::Imu,
        BaseModule::Bumper,
    ];

    /// Its place in [`BaseModule::ALL`], for per-module arrays.
    pub fn index(self) -> usize {
        match self {
            BaseModule::Drive => 0,
            BaseModule::Sonar => 1,
            BaseModule::Imu => 2,
            BaseModule::Bumper => 3,
        }
    }
}

impl fmt::Display for BaseModule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BaseModule::Drive => "drive",
            BaseModule::Sonar => "sonar",
            BaseModule::Imu => "imu",
            BaseModule::Bumper => "bumper",
        })
    }
}

/// What the bus itself reported (an error frame, or a failed send).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum BusFault {
    /// The controller went bus-off: it neither sends nor receives.
    BusOff,
    /// The controller reached error-passive.
    ErrorPassive,
    /// The controller reached the error-warning level.
    ErrorWarning,
    /// A frame we sent was not acknowledged: nobody else is on the bus.
    NoAck,
    /// Frames were lost on receive (controller, socket or in-process queue).
    RxOverflow,
    /// The transmit queue is full: frames we send do not leave.
    TxFull,
    /// Any other error the bus reported (protocol, transceiver, restart).
    Other,
    /// The interface is gone.
    Closed,
}

impl fmt::Display for BusFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BusFault::BusOff => "bus-off",
            BusFault::ErrorPassive => "error-passive",
            BusFault::ErrorWarning => "error-warning",
            BusFault::NoAck => "no acknowledgement",
            BusFault::RxOverflow => "receive overflow",
            BusFault::TxFull => "transmit queue full",
            BusFault::Other => "bus error",
            BusFault::Closed => "interface closed",
        })
    }
}

/// A reason the base must not move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum BaseFault {
    /// A module has not been heard within its limit.
    Silent(BaseModule),
    /// A module says it is in fault or not operational (its status or its
    /// heartbeat).
    ModuleFault(BaseModule),
    /// The bus reported an error.
    Bus(BusFault),
    /// The encoders jumped further than the base can move: odometry is not
    /// to be trusted until they count sensibly again.
    EncoderJump,
    /// Another node sends drive commands: two masters on one bus.
    OtherMaster,
    /// The drive stopped itself: its own command watchdog found no
    /// DRIVE_CMD for 100 ms (the robot's computer stalled, say). A fault so
    /// that its braked wheels do not get the old speed back with the next
    /// command, and the operator restarts on purpose.
    DriveSelfStopped,
}

impl fmt::Display for BaseFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BaseFault::Silent(m) => write!(f, "{m} module silent"),
            BaseFault::ModuleFault(m) => write!(f, "{m} module in fault or not operational"),
            BaseFault::Bus(b) => write!(f, "CAN bus: {b}"),
            BaseFault::EncoderJump => f.write_str("impossible encoder jump"),
            BaseFault::OtherMaster => f.write_str("another node commands the drives"),
            BaseFault::DriveSelfStopped => f.write_str("the drive stopped by its own command watchdog"),
        }
    }
}
