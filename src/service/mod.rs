//! The HTTP service: API handlers, durable jobs and storage. The only floor that does I/O.
