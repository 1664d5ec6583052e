def report_image(*a, **k): raise NotImplementedError
