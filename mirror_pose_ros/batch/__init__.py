"""Many clips at once on a distributed engine (Dask's ``distributed``): :mod:`.clip` fits
one clip into its own folder atomically, :mod:`.run` schedules them, resumable."""
