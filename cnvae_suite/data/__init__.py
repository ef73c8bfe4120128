"""Stage 3, data: random-walk collection in the tasks and the HDF5 data set it writes."""
