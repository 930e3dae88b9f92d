//! The run's iceoryx2 services (to be written).
