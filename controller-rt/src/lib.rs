//! The 500 Hz parallel position/force controller (paper section 4.4.1), its safety supervisor,
//! robot backends and iceoryx2 endpoint.
