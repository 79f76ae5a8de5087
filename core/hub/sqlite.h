#pragma once
// A thin RAII layer over SQLite's C API: a connection, prepared statements with bound
// parameters, and transactions. Errors throw StoreError with SQLite's message.

#include <cstdint>
#include <filesystem>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>

struct sqlite3;
struct sqlite3_stmt;

namespace piazza::hub {

// The database could not be opened, read or written (not a user error).
class StoreError : public std::runtime_error {
 public:
  // `sqlite_code`: SQLite's primary result code (SQLITE_FULL: the disk is full), 0 if none.
  explicit StoreError(const std::string& message, int sqlite_code = 0)
      : std::runtime_error(message), sqlite_code_(sqlite_code) {}
  int sqlite_code() const { return sqlite_code_; }
  bool disk_full() const;

 private:
  int sqlite_code_ = 0;
};

class SqliteStatement;

class SqliteDatabase {
 public:
  // Opens (creating if needed) the database file, in WAL mode with full synchronous
  // commits so that a committed transaction survives a crash of the process or the machine.
  explicit SqliteDatabase(const std::filesystem::path& path);
  ~SqliteDatabase();
  SqliteDatabase(const SqliteDatabase&) = delete;
  SqliteDatabase& operator=(const SqliteDatabase&) = delete;

  void Execute(std::string_view sql);  // One or more statements without parameters.
  SqliteStatement Prepare(std::string_view sql);
  int64_t LastInsertRowId() const;
  int Changes() const;
  sqlite3* handle() const { return db_; }

 private:
  sqlite3* db_ = nullptr;
  std::filesystem::path path_;
};

// A prepared statement. Bind parameters by 1-based index, then Step() until it returns
// false; columns are read by 0-based index.
class SqliteStatement {
 public:
  SqliteStatement(sqlite3* db, std::string_view sql);
  ~SqliteStatement();
  SqliteStatement(SqliteStatement&& other) noexcept;
  SqliteStatement(const SqliteStatement&) = delete;
  SqliteStatement& operator=(const SqliteStatement&) = delete;

  SqliteStatement& Bind(int index, int64_t value);
  SqliteStatement& Bind(int index, double value);
  SqliteStatement& Bind(int index, std::string_view value);
  SqliteStatement& Bind(int index, const char* value) {
    return Bind(index, std::string_view(value));
  }
  SqliteStatement& Bind(int index, std::optional<double> value);
  SqliteStatement& BindNull(int index);
  // Runs to the next row; false when done. Throws StoreError on failure (e.g. a constraint).
  bool Step();
  void Run() {  // Steps once for a statement that returns no rows.
    while (Step()) {
    }
  }

  int64_t Int(int column) const;
  double Real(int column) const;
  std::string Text(int column) const;
  bool IsNull(int column) const;
  std::optional<double> OptionalReal(int column) const;

 private:
  sqlite3* db_;
  sqlite3_stmt* statement_ = nullptr;
};

// BEGIN IMMEDIATE ... COMMIT; rolls back when destroyed without Commit().
class SqliteTransaction {
 public:
  explicit SqliteTransaction(SqliteDatabase& db);
  ~SqliteTransaction();
  SqliteTransaction(const SqliteTransaction&) = delete;
  SqliteTransaction& operator=(const SqliteTransaction&) = delete;
  void Commit();

 private:
  SqliteDatabase& db_;
  bool done_ = false;
};

}  // namespace piazza::hub
