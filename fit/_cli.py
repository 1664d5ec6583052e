def cli_main(*a): raise NotImplementedError
