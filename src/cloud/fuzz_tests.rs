//! Random mutations of valid files of every format: readers must return, never panic.
