"""What the FMI 3.0 tests share (imported by tests/test_fmi3_*.py; pytest puts this
folder on sys.path): an importer's log callback, and an FMU extracted with its value
references by name."""

import fmpy


class Log(list):
    """An fmi3 logMessage callback keeping (status, message)."""

    def __call__(self, env, status, category, message):
        self.append((status, message.decode()))

    def text(self):
        return "\n".join(m for _, m in self)


def extracted(path, folder):
    """(unzip directory, model description, name -> value reference) of the FMU at path,
    extracted into folder."""
    unzipped = fmpy.extract(str(path), str(folder))
    md = fmpy.read_model_description(str(path))
    return unzipped, md, {v.name: v.valueReference for v in md.modelVariables}
