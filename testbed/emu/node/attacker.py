"""placeholder"""
class Attacker:
    def __init__(self, node, config): self.node=node
    def start(self): pass
    def report(self): return {}
