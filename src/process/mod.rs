//! Per-frame processing: raw format conversion, depth filters, demosaicing, registration, point
//! clouds, and
//! the fused chain that runs them all on reused buffers.

pub mod chain;
pub mod demand;
pub mod demosaic;
pub mod filter;
pub mod kernel;
pub mod raw;
pub mod registration;
