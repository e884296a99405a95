!!python/object:collections.OrderedDict {}
