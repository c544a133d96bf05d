"""The one error type a bad scenario raises: it names the field and the problem in one line."""


class ScenarioError(ValueError):
    def __init__(self, field: str, problem: str):
        super().__init__(f"{field}: {problem}")
        self.field = field
        self.problem = problem
